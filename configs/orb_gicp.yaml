# A faster combination: ORB features with FLANN/LSH matching, 3D RANSAC, and small-gicp's GICP.
features:
  type: orb
  max_features: 1500
  image_scale: 1.0   # ORB on the full-size image (a change of type keeps the default SIFT's half size)
matcher:
  type: flann
  ratio: 0.8
estimator:
  type: ransac_3d
registration:
  type: gicp
  method: GICP
  voxel_m: 0.02
