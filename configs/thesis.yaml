# The thesis's method as written: SIFT on the colour image, ratio-test matching, homography RANSAC to
# reject outlier matches, a rigid fit of the surviving depth-lifted pairs as the initial alignment, and
# IRLS robust ICP (its best variant) to refine it. Features are extracted and matched on every frame (no
# optical-flow tracking between keyframes), on the full-size image.
pipeline:
  flow_tracking: false
  # the thesis accepts ICP from a motion-model guess as it comes; its IRLS (converged at 1e-5 m / rad) seldom
  # meets that tolerance in 30 iterations, so requiring convergence lost 20 of fr1_rpy's 150 frames
  fallback_must_converge: false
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
  # IRLS's own scale: 2 cm voxels of every second pixel, 30 iterations to 1e-5 m / rad (a change of type keeps
  # the default section's sampling, which is chosen for VGICP)
  voxel_m: 0.02
  pixel_stride: 2
  max_iterations: 30
  translation_eps_m: 1.0e-5
  rotation_eps_rad: 1.0e-5
