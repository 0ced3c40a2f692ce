"""Files: camera files, TUM trajectories and folders, slamkit's MCAP recording format, and a run's outputs."""
