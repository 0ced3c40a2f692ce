"""The front end: registering frames to keyframes (``registrar``), following keypoints by
optical flow between keyframes (``flow``) and the tracking state machine
(``tracker``). Imports the core and the plugin contract."""
