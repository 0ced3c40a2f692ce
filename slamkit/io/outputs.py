"""A run's folder: every file a run writes, each as soon as what it holds is computed.

- ``config.yaml``: before the first frame, the fully resolved configuration;
- ``trajectory.txt``, ``trajectory_odometry.txt``: line by line as frames are tracked (``trajectory.txt`` is
  rewritten optimized at the end);
- ``keyframes.g2o``, ``map.ply``, ``map_segmentN.ply``, ``floorplan.png`` and ``.json``: at the end, from the
  mapper's result;
- ``stats.json``: at the end, however the run ends.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..mapping.graph import PoseGraph
from ..mapping.mapper import MapResult
from ..mapping.voxel_map import VoxelMap
from .trajectory import TrajectoryWriter

__all__ = ["RunOutputs", "write_ply"]


def write_ply(path: Path, points: NDArray[np.float64], colors_bgr: NDArray[np.uint8]) -> None:
    """Binary little-endian PLY of coloured points (float32 xyz, uint8 rgb): MeshLab, CloudCompare, Open3D."""
    from plyfile import PlyData, PlyElement

    v = np.empty(len(points), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    v["x"], v["y"], v["z"] = points[:, 0], points[:, 1], points[:, 2]
    v["red"], v["green"], v["blue"] = colors_bgr[:, 2], colors_bgr[:, 1], colors_bgr[:, 0]
    PlyData([PlyElement.describe(v, "vertex")], byte_order="<").write(str(path))


def _write_map(path: Path, vmap: VoxelMap) -> None:
    write_ply(path, vmap.points, vmap.colors_bgr)


class RunOutputs:
    """The files of one run in ``folder`` (created if missing)."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._trajectory: TrajectoryWriter | None = None
        self._odometry: TrajectoryWriter | None = None

    def write_config(self, config: ResolvedConfig) -> None:
        config.dump(self.folder / "config.yaml")

    def open_trajectories(self) -> None:
        self._trajectory = TrajectoryWriter(self.folder / "trajectory.txt")
        self._odometry = TrajectoryWriter(self.folder / "trajectory_odometry.txt")

    def tracked(self, stamp: float, T_world_cam: NDArray[np.float64]) -> None:
        """A tracked frame's odometry pose, into both trajectories (``trajectory.txt`` is replaced by the optimized
        poses at the end, when the mapping succeeds)."""
        assert self._trajectory is not None and self._odometry is not None
        self._trajectory.write(stamp, T_world_cam)
        self._odometry.write(stamp, T_world_cam)

    def close_trajectories(self) -> None:
        for writer in (self._trajectory, self._odometry):
            if writer is not None:
                writer.close()

    def write_map(self, result: MapResult, graph: PoseGraph) -> None:
        """The optimized trajectory, the pose graph, the maps and the floor plan; ``result.summary`` learns the
        graph file's name."""
        with TrajectoryWriter(self.folder / "trajectory.txt") as traj:
            for stamp, T in result.frames:
                traj.write(stamp, T)
        saved = graph.save(self.folder / "keyframes.g2o")
        result.summary["graph_file"] = saved.name if saved else None
        for g, part in result.apart.items():
            _write_map(self.folder / f"map_segment{g}.ply", part)
        if len(result.map):
            _write_map(self.folder / "map.ply", result.map)
        if result.floorplan is not None:
            img, meta = result.floorplan
            cv2.imwrite(str(self.folder / "floorplan.png"), img)
            (self.folder / "floorplan.json").write_text(json.dumps(meta, indent=1))

    def write_stats(self, doc: dict[str, Any]) -> None:
        """``stats.json``, written to a temporary name and renamed, so it is whole or the previous one."""
        path = self.folder / "stats.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=1, default=_json_default))
        tmp.replace(path)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
