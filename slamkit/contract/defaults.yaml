# slamkit's default pipeline: the thesis's method in its honest form.
# SIFT features -> ratio-test matching -> 3D-3D RANSAC initial motion -> ICP refinement against the current
# keyframe -> GTSAM pose graph with local edges and verified loop closures. Between keyframes the keyframe's
# keypoints are followed by optical flow (pipeline.flow_tracking), so SIFT runs on keyframes only.
# Why these values (the benchmarks that chose them: benchmarks/registration.py for frame pairs,
# benchmarks/pipeline.py --starts for whole runs; their tables are in docs/benchmarks/):
# - SIFT on the half-size image: OpenCV's SIFT doubles its input first, so this is the full-size image without
#   the upsampled octave, several times cheaper; the lower contrast threshold keeps enough keypoints.
# - VGICP (Koide et al. 2021: the keyframe's points as Gaussians on a voxel map, looked up instead of searched):
#   as accurate as GICP on frame pairs and faster per registration.
# - 3 cm voxels of every fourth pixel at 640x480: at indoor range the pixels are then not sparser than the
#   voxels; denser sampling costs more without a gain over several start frames.
# - converged at 0.1 mm / 1e-4 rad: far below the sensor's noise.
# - loop candidates from a bag of visual words (the packaged vocabulary, built from synthetic scenes the tests do
#   not use): on a synthetic loop it finds the return to the start that a thumbnail descriptor misses
#   (benchmarks/place_recognition.py); loop_closure.type=thumbnail is the baseline.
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
  type: bow
bundle_adjustment: null
surface: null
