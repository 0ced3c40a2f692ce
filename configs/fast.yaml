# Speed first on two CPU cores: ORB features, GICP on 3 cm voxels of every second pixel, fewer extra graph
# edges per keyframe; the pose graph and loop closure run in the background worker (mapping.background).
features:
  type: orb
  max_features: 700
matcher:
  type: bf_ratio
  ratio: 0.8
estimator:
  type: ransac_3d
  max_iterations: 300
registration:
  type: gicp
  method: GICP
  voxel_m: 0.03
  pixel_stride: 2
  max_correspondence_m: 0.05
  max_iterations: 20
mapping:
  local_edges: 1
  loop_candidates: 1
