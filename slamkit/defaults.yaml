# slamkit's default pipeline: the thesis's method in its honest form.
# SIFT features -> ratio-test matching -> 3D-3D RANSAC initial motion -> ICP refinement against the current
# keyframe (GICP: the most accurate and the fastest variant in benchmarks/registration.py) -> GTSAM pose graph
# with local edges and verified loop closures.
source:
  type: tum
preprocess:
  - type: depth_range
    min_m: 0.3
    max_m: 4.5
features:
  type: sift
  max_features: 1000
matcher:
  type: bf_ratio
  ratio: 0.8
estimator:
  type: ransac_3d
registration:
  type: gicp
  method: GICP
  voxel_m: 0.02
  max_correspondence_m: 0.05
pipeline:
  min_inliers: 12
keyframes:
  type: motion
backend:
  type: gtsam
loop_closure:
  type: thumbnail
