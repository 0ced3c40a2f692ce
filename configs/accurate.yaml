# Accuracy first: SIFT on the full-size image, GICP at 2 cm with tight convergence, one more local edge per
# keyframe.
features:
  type: sift
  max_features: 2000
  image_scale: 1.0
  contrast_threshold: 0.04
registration:
  type: gicp
  method: GICP
  voxel_m: 0.02
  pixel_stride: 2
  max_iterations: 30
  max_correspondence_m: 0.05
  translation_eps_m: 1.0e-5
  rotation_eps_rad: 1.0e-5
mapping:
  local_edges: 3
