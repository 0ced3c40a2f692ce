# Real time on two CPU cores: ORB features, 3D RANSAC, GICP on coarser clouds; the pose graph and loop
# closure run in the background worker (mapping.background, on by default).
features:
  type: orb
  max_features: 1000
matcher:
  type: bf_ratio
  ratio: 0.8
estimator:
  type: ransac_3d
  max_iterations: 300
registration:
  type: gicp
  method: GICP
  voxel_m: 0.04
  pixel_stride: 4
  max_correspondence_m: 0.08
  max_iterations: 20
