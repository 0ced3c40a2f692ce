width: 320
height: 240
fx: 262.5
fy: 262.5
cx: 159.5
cy: 119.5
distortion: []
depth_scale: 5000.0
