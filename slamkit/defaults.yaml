# slamkit's default pipeline: the thesis's method in its honest form.
# SIFT features -> ratio-test matching -> 3D-3D RANSAC initial motion -> ICP refinement against the current
# keyframe (GICP: the most accurate and the fastest variant in benchmarks/registration.py) -> GTSAM pose graph
# with local edges and verified loop closures.
# SIFT runs on the half-size image (OpenCV's SIFT doubles its input first, so this is the full-size image
# without the upsampled octave: about 4x cheaper), with a lower contrast threshold to keep enough keypoints;
# GICP on 3 cm voxels of every fourth pixel at 640x480 (1.5 cm apart at 2 m, 3 cm at 4 m: not coarser than the
# voxels; over four start frames of each TUM excerpt every third pixel gave fr1_xyz 1.36 cm as well and fr1_rpy
# 3.37 against 2.86 cm, at more cost), converged at 0.1 mm / 1e-4 rad (far below the sensor's noise); it takes
# 3-5 iterations.
# In its voxelized form (VGICP, Koide et al. 2021: the keyframe's points as Gaussians on a 5 cm voxel map,
# looked up instead of searched): on frame pairs of both TUM excerpts 1, 4 and 8 frames apart it is as
# accurate as GICP (median errors within 0.1 cm and 0.2 deg either way) and 25-45 % faster per registration.
# Between keyframes the keyframe's keypoints are followed by optical flow (pipeline.flow_tracking).
source:
  type: tum
preprocess:
  - type: depth_range
    min_m: 0.3
    max_m: 4.5
features:
  type: sift
  max_features: 1000
  image_scale: 0.5
  contrast_threshold: 0.02
matcher:
  type: bf_ratio
  ratio: 0.8
estimator:
  type: ransac_3d
registration:
  type: gicp
  method: VGICP
  voxel_m: 0.03
  pixel_stride: 4
  max_iterations: 15
  max_correspondence_m: 0.05
  translation_eps_m: 1.0e-4
  rotation_eps_rad: 1.0e-4
pipeline:
  min_inliers: 12
keyframes:
  type: motion
backend:
  type: gtsam
loop_closure:
  type: thumbnail
