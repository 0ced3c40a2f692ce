"""TUM-format trajectories: ``timestamp tx ty tz qx qy qz qw`` per line, camera-to-world."""

from __future__ import annotations

from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..core.errors import DataError
from ..core.geometry import quat_xyzw_from_rotation
from ..core.text import read_text
from ..core.types import StampedPose

__all__ = ["MAX_POSITION_M", "TrajectoryWriter", "format_tum_line", "read_tum", "write_tum"]

#: no camera pose is this far from its origin (and no quaternion component this large): beyond it the numbers of an
#: alignment overflow (an SVD of 1e308), so a file that holds one is refused, not scored
MAX_POSITION_M = 1e6


def format_tum_line(timestamp: float, T_world_cam: NDArray[np.float64]) -> str:
    t = T_world_cam[:3, 3]
    q = quat_xyzw_from_rotation(T_world_cam[:3, :3])
    return f"{timestamp:.6f} " + " ".join(_fixed(v) for v in (*t, *q))


def _fixed(v: float) -> str:
    """``v`` to 9 decimals, a value that rounds to zero written "0.000000000" whatever its sign (an optimizer's
    sub-nanometre noise, such as the gauge keyframe's under a stiff prior, does not change the file)."""
    text = f"{v:.9f}"
    return "0.000000000" if text == "-0.000000000" else text


def write_tum(path: Path, poses: list[StampedPose]) -> None:
    with open(path, "w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw (T_world_cam)\n")
        for p in poses:
            fh.write(format_tum_line(p.timestamp, p.T_world_cam) + "\n")


def read_tum(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Read a TUM trajectory: returns (N timestamps, Nx4x4 T_world_cam), sorted by time.

    Comments and blank lines are skipped; a malformed line, NaN, a position beyond ``MAX_POSITION_M``, a zero
    quaternion or an empty file is a ``DataError`` naming the file and line. Duplicate timestamps keep the first pose.
    """
    path = Path(path)
    lines = read_text(path, "trajectory file", DataError).splitlines()
    rows = []
    for no, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise DataError(f"{path}:{no}: expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise DataError(f"{path}:{no}: not a number in {s!r}") from None
        if not np.all(np.isfinite(vals)):
            raise DataError(f"{path}:{no}: NaN or infinite value")
        if max(abs(v) for v in vals[1:4]) > MAX_POSITION_M or max(abs(v) for v in vals[4:]) > MAX_POSITION_M:
            raise DataError(f"{path}:{no}: a value beyond {MAX_POSITION_M:g} (metres or quaternion): not a camera pose")
        rows.append(vals)
    if not rows:
        raise DataError(f"{path}: no poses (empty or only comments)")
    data = np.asarray(rows)
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    keep = np.concatenate([[True], np.diff(data[:, 0]) > 0])
    data = data[keep]
    q = data[:, 4:8]
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 1e-6):
        bad = int(np.argmax(norms < 1e-6))
        raise DataError(f"{path}: pose at t={data[bad, 0]:.6f} has a zero quaternion")
    T = np.tile(np.eye(4), (len(data), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q / norms[:, None]).as_matrix()
    T[:, :3, 3] = data[:, 1:4]
    return data[:, 0], T


class TrajectoryWriter:
    """Appends poses to a TUM file as they are estimated, flushed per line, so a crash loses nothing."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fh: IO[str] = open(self.path, "w")
        self._fh.write("# timestamp tx ty tz qx qy qz qw (T_world_cam)\n")
        self._fh.flush()

    def write(self, timestamp: float, T_world_cam: NDArray[np.float64]) -> None:
        self._fh.write(format_tum_line(timestamp, T_world_cam) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
