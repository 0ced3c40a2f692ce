"""Tools built on sessions: calibration (intrinsics, depth correction, depth latency, disparity gradient),
measurements on a run's map, comparisons of variants with their report, benchmarks, the relative pose of two
frames."""
