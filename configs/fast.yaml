# Speed first on two CPU cores: the default with fewer SIFT keypoints (they are extracted on keyframes only)
# and VGICP on every sixth pixel at 640x480 (the default: every fourth); the pose graph and loop closure run
# in the background worker. Over four start frames of each TUM excerpt (README) every sixth pixel cost fr1_rpy
# 2.85 -> 2.97 cm mean ATE (fr1_xyz 1.37 -> 1.36) and cut the p95 frame time by a fifth.
features:
  type: sift
  max_features: 500
  contrast_threshold: 0.03
registration:
  type: gicp
  pixel_stride: 6
