# The thesis's ICP study as a command: its four ICP variants on one SIFT + RANSAC seed, beside modern variants.
#   slamkit compare ../shared/data/tum_fr1_xyz_head150 ../shared/data/tum_fr1_rpy_head150 \
#     --study configs/studies/thesis.yaml --starts 0 20 40 60 -j 2 -o runs/thesis_study
# The base is the thesis's method (configs/thesis.yaml) without its ICP: SIFT on every frame, ratio-test matching,
# homography RANSAC, the depth-lifted inliers as the initial alignment. Every variant samples the depth the same
# way (2 cm voxels of every second pixel, 30 iterations, converged at 1e-5 m / rad) and changes only its ICP;
# the irls variant is configs/thesis.yaml itself (tests/test_compare.py checks that).
config:
  pipeline:
    flow_tracking: false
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
    voxel_m: 0.02
    pixel_stride: 2
    max_iterations: 30
    translation_eps_m: 1.0e-5
    rotation_eps_rad: 1.0e-5
variants:
  # the thesis's four (section 4.8)
  point_to_point_random: [registration.type=point_to_point_random]
  point_to_point_matched: [registration.type=point_to_point_matched]
  point_to_point_kdtree: [registration.type=point_to_point_kdtree]
  irls: [registration.type=irls, registration.kernel=tukey, registration.metric=point_to_point]
  # modern variants on the same seed and sampling
  point_to_plane: [registration.type=point_to_plane]
  vgicp: [registration.type=gicp]
  kiss_icp: [registration.type=kiss_icp]
  rgbd_odometry: [registration.type=rgbd_odometry]   # photometric + geometric (OpenCV); it takes no feature seed
reference:
  title: "The thesis (3D Indoor Depth Mapping Using SIFT Feature Based ICP Registration, section 4.8 and chapter 5)"
  says: >-
    of its four ICP variants (standard ICP with random points, standard ICP with matched points, ICP with a k-d
    tree, IRLS robust ICP) IRLS gave the best results, in accuracy and in runtime. Its runtime figure (4.1) is not
    in the text, and it measured the map against the room, not the trajectory against ground truth, so only the
    ranking can be compared.
  best: irls
  among: [point_to_point_random, point_to_point_matched, point_to_point_kdtree, irls]
