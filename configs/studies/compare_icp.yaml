# Every ICP variant on the default pipeline:
#   slamkit compare ../shared/data/tum_fr1_xyz_head150 --study configs/studies/compare_icp.yaml --starts 0 20 40 60 -o runs/icp
# Every variant gets the default's SIFT / ratio-test / 3D-RANSAC initial alignment and its depth sampling (the
# registration section's shared settings); only the ICP changes. The thesis's own study: configs/studies/thesis.yaml.
variants:
  point_to_point_random: [registration.type=point_to_point_random]
  point_to_point_matched: [registration.type=point_to_point_matched]
  point_to_point_kdtree: [registration.type=point_to_point_kdtree]
  irls: [registration.type=irls]
  point_to_plane: [registration.type=point_to_plane]
  gicp: [registration.type=gicp]
  kiss_icp: [registration.type=kiss_icp]
  rgbd_odometry: [registration.type=rgbd_odometry]   # photometric + geometric (OpenCV), no feature seed
