"""A run's folder: every file a run writes, each as soon as what it holds is computed.

- ``config.yaml``: before the first frame, the fully resolved configuration (rewritten with the camera once the
  source says which it is);
- ``run.log``: the run's log, as it goes (``slamkit.core.logs.RunLog``);
- ``trajectory.txt``, ``trajectory_odometry.txt``: line by line as frames are tracked (``trajectory.txt`` is
  rewritten optimized at the end);
- ``keyframes.g2o``, ``map.ply``, ``map_segmentN.ply``, ``mesh.ply`` (with a ``surface`` stage), ``floorplan.png``
  and ``.json``, ``floorplan.pgm`` and ``.yaml`` (a ROS map_server map): at the end, from the mapper's result;
- ``stats.json``: at the end, however the run ends.

Every file written whole is written by ``slamkit.io.files`` (a temporary name, then renamed).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..core.camera import CameraChoice
from ..core.errors import OutputError
from ..io.files import replacing, write_floorplan, write_mesh_ply, write_ply, write_text
from ..io.trajectory import TrajectoryWriter
from ..mapping.graph import PoseGraph
from ..mapping.mapper import MapResult
from ..mapping.voxel_map import VoxelMap

__all__ = ["LOCK_NAME", "RUN_FILES", "RunOutputs"]

#: held by the run writing into a folder
LOCK_NAME = ".slamkit.lock"

#: what a run writes (a folder holding any of them holds a run); ``map_segment*.ply`` too, and run.mcap is the
#: mcap_output sink's default
RUN_FILES = ("config.yaml", "stats.json", "trajectory.txt", "trajectory_odometry.txt", "keyframes.g2o", "map.ply",
             "mesh.ply", "floorplan.png", "floorplan.json", "floorplan.pgm", "floorplan.yaml", "run.mcap", "run.log",
             "run_camera.yaml")


def _write_map(path: Path, vmap: VoxelMap) -> None:
    write_ply(path, vmap.points, vmap.colors_bgr)


class RunOutputs:
    """The files of one run in ``folder``, which ``prepare`` makes ready: a folder that holds a run already is refused
    unless ``overwrite``, which clears that run's files first (so nothing of the old run stays beside the new one)."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._trajectory: TrajectoryWriter | None = None
        self._odometry: TrajectoryWriter | None = None
        self._lock_fd: int | None = None

    def prepare(self, overwrite: bool = False, inputs: Sequence[Path] = ()) -> None:
        """The folder made, locked for this run (a second run into it is refused while this one runs), and, with
        ``overwrite``, an old run's files removed: never one of the run's ``inputs`` (its recording, its config)."""
        f = self.folder
        if f.exists() and not f.is_dir():
            raise OutputError(f"output folder {f} is a file; choose another -o")
        try:
            f.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"output folder {f} cannot be made ({exc.strerror or exc}); choose another -o") from None
        self._lock()
        old = [p for p in (*(f / n for n in RUN_FILES), *f.glob("map_segment*.ply")) if p.exists()]
        if old and not overwrite:
            self.release()
            raise OutputError(f"output folder {f} holds a run already ({old[0].name}); choose another -o, or pass "
                              "--overwrite to replace it")
        kept = {p.resolve() for p in inputs}
        ours = [p for p in old if p.resolve() in kept]
        if ours:
            self.release()
            raise OutputError(f"{ours[0]} is this run's input and has the name of a file a run writes: --overwrite "
                              "would delete it; choose another -o")
        try:
            for p in old:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            probe = f / ".slamkit-write-test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise OutputError(f"output folder {f} is not writable ({exc.strerror or exc}); choose another -o") from None

    def _lock(self) -> None:
        """An exclusive lock on ``.slamkit.lock`` in the folder, held until ``release`` (or the process ends: the
        system drops it, so a killed run leaves no stale lock)."""
        path = self.folder / LOCK_NAME
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"output folder {self.folder} is not writable ({exc.strerror or exc}); choose another -o") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise OutputError(f"output folder {self.folder} is being written by another run (process {holder}); "
                              "wait for it to end, or choose another -o") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def release(self) -> None:
        """The folder's lock given back (the end of the run)."""
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def write_config(self, config: ResolvedConfig, camera: dict[str, Any] | None = None) -> None:
        """The resolved config; ``camera`` (the source's camera mapping, once known) replaces ``source.camera``."""
        data = config.to_dict()
        if camera is not None and isinstance(data.get("source"), dict) and "camera" in data["source"]:
            data["source"]["camera"] = camera
        write_text(self.folder / "config.yaml", yaml.safe_dump(data, sort_keys=False))

    def write_camera(self, camera: CameraChoice | None, calibration: dict[str, Any] | None) -> None:
        """``run_camera.yaml``, once the camera is known: the run's camera with the depth latency the run measured,
        as a camera file to reuse (none where it measured none). Not ``camera.yaml``: a run may write into the
        folder of its recording, whose camera file that is."""
        latency = (calibration or {}).get("depth_latency")
        if camera is not None and latency is not None and latency["determined"]:
            data = {**camera.as_mapping(), "depth_latency_s": latency["applied_s"]}
            write_text(self.folder / "run_camera.yaml", yaml.safe_dump(data, sort_keys=False))

    def open_trajectories(self) -> None:
        try:
            self._trajectory = TrajectoryWriter(self.folder / "trajectory.txt")
            self._odometry = TrajectoryWriter(self.folder / "trajectory_odometry.txt")
        except OSError as exc:
            raise OutputError(f"the trajectories in {self.folder} cannot be written ({exc.strerror or exc})") from None

    def tracked(self, stamp: float, T_world_cam: NDArray[np.float64]) -> None:
        """A tracked frame's odometry pose, into both trajectories (``trajectory.txt`` is replaced by the optimized
        poses at the end, when the mapping succeeds)."""
        assert self._trajectory is not None and self._odometry is not None
        try:
            self._trajectory.write(stamp, T_world_cam)
            self._odometry.write(stamp, T_world_cam)
        except OSError as exc:
            raise OutputError(f"the trajectories in {self.folder} cannot be written ({exc.strerror or exc})") from None

    def close_trajectories(self) -> None:
        for writer in (self._trajectory, self._odometry):
            if writer is not None:
                writer.close()

    def write_trajectory(self, name: str, frames: list[tuple[float, NDArray[np.float64]]]) -> None:
        """A trajectory file (stamp, T_world_cam per frame), whole or the previous one."""
        with replacing(self.folder / name) as tmp, TrajectoryWriter(tmp) as traj:
            for stamp, T in frames:
                traj.write(stamp, T)

    def write_map(self, result: MapResult, graph: PoseGraph, trajectory: bool = True) -> dict[str, str]:
        """The optimized trajectory (unless not ``trajectory``: a map several runs shared), the pose graph, the maps
        and the floor plan, each on its own: one that cannot be written (a full disk) is left as it was and the
        others are still written. What could not be written, with why; ``result.summary`` learns the graph file's
        name (None where it was not written)."""
        failed: dict[str, str] = {}

        def attempt(name: str, write: Callable[[], Any]) -> Any:
            try:
                return write()
            except OutputError as exc:
                failed[name] = str(exc)
                return None

        if trajectory:
            attempt("trajectory.txt", lambda: self.write_trajectory("trajectory.txt", result.frames))
        result.summary["graph_file"] = "keyframes.g2o" if attempt("keyframes.g2o", lambda: self._write_graph(graph)) \
            else None
        for g, part in result.apart.items():
            attempt(f"map_segment{g}.ply", partial(_write_map, self.folder / f"map_segment{g}.ply", part))
        if len(result.map):
            attempt("map.ply", lambda: _write_map(self.folder / "map.ply", result.map))
        m = result.mesh
        if m is not None and len(m):
            attempt("mesh.ply", lambda: write_mesh_ply(self.folder / "mesh.ply", m.vertices, m.triangles, m.colors_bgr))
        plan = result.floorplan
        if plan is not None:
            attempt("floorplan.png", lambda: write_floorplan(self.folder, plan))
        return failed

    def _write_graph(self, graph: PoseGraph) -> bool:
        with replacing(self.folder / "keyframes.g2o") as tmp:
            return graph.save(tmp) is not None  # (False: the backend writes no graph file)

    def write_stats(self, doc: dict[str, Any]) -> None:
        """``stats.json``, whole or the previous one."""
        write_text(self.folder / "stats.json", json.dumps(doc, indent=1, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
