# Speed first on two CPU cores: the default with fewer SIFT keypoints (they are extracted on keyframes only)
# and VGICP on every fourth pixel; the pose graph and loop closure run in the background worker.
features:
  type: sift
  max_features: 500
  contrast_threshold: 0.03
registration:
  type: gicp
  pixel_stride: 4
