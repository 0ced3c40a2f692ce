# The thesis's method as written: SIFT on the colour image, ratio-test matching, homography RANSAC to
# reject outlier matches, a rigid fit of the surviving depth-lifted pairs as the initial alignment, and
# IRLS robust ICP (its best variant) to refine it. Features are extracted and matched on every frame (no
# optical-flow tracking between keyframes), on the full-size image.
pipeline:
  flow_tracking: false
features:
  type: sift
  max_features: 1500
  image_scale: 1.0
  contrast_threshold: 0.04
matcher:
  type: bf_ratio
  ratio: 0.75
estimator:
  type: homography_ransac
  method: ransac
  reprojection_px: 3.0
registration:
  type: irls
  kernel: tukey
  metric: point_to_point
