"""The front end: registering frames to keyframes (:mod:`~slamkit.frontend.registrar`), following keypoints by
optical flow between keyframes (:mod:`~slamkit.frontend.flow`) and the tracking state machine
(:mod:`~slamkit.frontend.tracker`). Imports the core and the plugin contract."""
