# Speed first on two CPU cores: the default's half-size SIFT with fewer keypoints, GICP on every third pixel
# with fewer iterations; the pose graph and loop closure run in the background worker (mapping.background).
features:
  type: sift
  max_features: 600
  image_scale: 0.5
  contrast_threshold: 0.03
registration:
  type: gicp
  method: GICP
  voxel_m: 0.03
  pixel_stride: 3
  max_correspondence_m: 0.05
  max_iterations: 15
  translation_eps_m: 1.0e-4
  rotation_eps_rad: 1.0e-4
