"""Files: camera files, TUM trajectories and folders, slamkit's MCAP recording format, the map file, and files written
whole (a run's folder is the session's: ``slamkit.session.outputs``)."""
