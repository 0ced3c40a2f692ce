# The freiburg1 Kinect as the TUM RGB-D benchmark publishes its calibration: slamkit's freiburg1 preset without
# the disparity gradient slamkit measures (`slamkit calibrate disparity`). benchmarks/docs_tables.sh runs the
# default pipeline with it to show what the gradient gives.
width: 640
height: 480
fx: 517.3
fy: 516.5
cx: 318.6
cy: 255.3
distortion: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
depth_scale: 5000.0
depth_readout_s: 0.03333333333333333
