# Accuracy first: SIFT on the full-size image (2000 keypoints) for keyframes and their verification, and one
# more local edge per keyframe (4); the default's VGICP on 3 cm voxels of every fourth pixel (at 640x480).
# Measured over four start frames of each TUM excerpt (README): denser ICP (2 cm voxels, every second
# pixel) helped fr1_xyz a little (1.36 -> 1.33 cm) but hurt fr1_rpy (3.03 -> 4.41 cm), so it is not used.
features:
  type: sift
  max_features: 2000
  image_scale: 1.0
  contrast_threshold: 0.04
mapping:
  local_edges: 4
