# Accuracy first: more SIFT features and one more local edge per keyframe; GICP at 2 cm as the default.
features:
  type: sift
  max_features: 2000
registration:
  type: gicp
  method: GICP
  voxel_m: 0.02
  max_correspondence_m: 0.05
mapping:
  local_edges: 3
