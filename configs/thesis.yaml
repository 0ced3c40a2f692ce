# The thesis's method as written: SIFT on the colour image, ratio-test matching, homography RANSAC to
# reject outlier matches, a rigid fit of the surviving depth-lifted pairs as the initial alignment, and
# IRLS robust ICP (its best variant) to refine it.
features:
  type: sift
  max_features: 1500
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
