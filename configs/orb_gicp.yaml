# A faster combination: ORB features with FLANN/LSH matching, 3D RANSAC, and small-gicp's GICP.
features:
  type: orb
  max_features: 1500
matcher:
  type: flann
  ratio: 0.8
estimator:
  type: ransac_3d
registration:
  type: gicp
  method: GICP
  voxel_m: 0.02
