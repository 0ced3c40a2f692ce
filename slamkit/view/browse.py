"""``slamkit view RUN``: a finished run's folder shown as a live run is: the trajectory (optimized and raw) against
the ground truth of its recording when the recording is still where config.yaml says, the keyframe graph, the map,
the floor plan, and the per-frame stats over time."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..core.camera import camera_from_dict
from ..core.errors import DataError, SlamkitError
from ..core.types import StampedPose
from ..io.trajectory import read_tum
from ..session.session import Session
from .live import ViewBackend
from .scene import FinalUpdate, FrameUpdate, GraphUpdate, MeshUpdate, StartUpdate

__all__ = ["browse"]


def _poses(path: Path) -> list[tuple[float, Any]]:
    if not path.is_file():
        return []
    t, T = read_tum(path)
    return list(zip(t.tolist(), T, strict=True))


def _graph(path: Path, edges: list[dict[str, Any]]) -> GraphUpdate | None:
    if not path.is_file():
        return None
    from scipy.spatial.transform import Rotation

    poses: dict[int, Any] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if parts and parts[0] == "VERTEX_SE3:QUAT" and len(parts) == 9:
            T = np.eye(4)
            T[:3, 3] = [float(v) for v in parts[2:5]]
            T[:3, :3] = Rotation.from_quat([float(v) for v in parts[5:9]]).as_matrix()
            poses[int(parts[1])] = T
    return GraphUpdate(poses, [(int(e["a"]), int(e["b"]), str(e.get("kind", "odometry"))) for e in edges])


def _vertices(v: Any) -> tuple[Any, Any]:
    """A PLY vertex element's positions (float32) and RGB colours (grey where it has none)."""
    pts = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float32)
    names = v.data.dtype.names or ()
    cols = (np.column_stack([v["red"], v["green"], v["blue"]]).astype(np.uint8) if "red" in names
            else np.full((len(pts), 3), 200, np.uint8))
    return pts, cols


def _map(path: Path) -> tuple[Any, Any]:
    if not path.is_file():
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    from plyfile import PlyData

    return _vertices(PlyData.read(str(path))["vertex"])


def _mesh(path: Path, say: Callable[[str], None]) -> MeshUpdate | None:
    """The run's mesh.ply (triangles, as slamkit writes it); None, said, where it cannot be read."""
    if not path.is_file():
        return None
    from plyfile import PlyData

    try:  # (a known list length reads the faces as one array, not one list per face)
        ply = PlyData.read(str(path), known_list_len={"face": {"vertex_indices": 3}})
        pts, rgb = _vertices(ply["vertex"])
        tri = np.asarray(ply["face"]["vertex_indices"], np.int32).reshape(-1, 3)
    except Exception as exc:  # a damaged or foreign file: the run is shown without it
        say(f"view: {path} cannot be read as a triangle mesh ({type(exc).__name__}: {exc}); shown without it")
        return None
    if len(tri) and (tri.min() < 0 or tri.max() >= len(pts)):
        say(f"view: {path} has triangles of vertices it does not hold; shown without it")
        return None
    return MeshUpdate(pts, tri, rgb)


def _ground_truth(run: Path, say: Callable[[str], None]) -> list[StampedPose] | None:
    try:
        source = Session.open(None, config=run / "config.yaml").source()
        try:
            return source.ground_truth()
        finally:
            source.close()
    except SlamkitError as exc:  # the recording moved, or has no ground truth
        say(f"view: no ground truth beside the run ({exc})")
        return None


def browse(run: Path, backend: ViewBackend, say: Callable[[str], None] = print) -> None:
    """Send the run in folder ``run`` to ``backend``: its frames' stats in time order, then the final state."""
    stats_file = run / "stats.json"
    if not stats_file.is_file():
        raise DataError(f"{run}: not a run folder (no stats.json); give the folder slamkit run wrote")
    try:
        stats = json.loads(stats_file.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"{stats_file}: not a stats file ({exc})") from None
    cam_rec = stats.get("camera") or {}
    cam_keys = ("width", "height", "fx", "fy", "cx", "cy", "distortion", "depth_scale")
    camera = camera_from_dict({k: cam_rec[k] for k in cam_keys if k in cam_rec}, f"{stats_file} camera") \
        if all(k in cam_rec for k in cam_keys[:6]) else None
    backend.start(StartUpdate(camera, _ground_truth(run, say)))
    odometry = _poses(run / "trajectory_odometry.txt")
    by_stamp = {round(t, 6): T for t, T in odometry}
    counts = {"tracked": 0, "lost": 0, "keyframes": 0, "loop_closures": 0}
    closed = [lp["keyframe"] for lp in (stats.get("mapping") or {}).get("loop_candidates", []) if lp.get("accepted")]
    for i, rec in enumerate(stats.get("per_frame", [])):
        ok = rec.get("status") == "ok"
        counts["tracked" if ok else "lost"] += 1
        counts["keyframes"] += bool(rec.get("new_keyframe"))
        counts["loop_closures"] += closed.count(rec["new_keyframe_id"]) if "new_keyframe_id" in rec else 0
        status = {"index": rec.get("index"), "stamp": rec.get("timestamp"), "status": rec.get("status"),
                  "reason": rec.get("reason"), "method": rec.get("method"), "frames": i + 1, **counts,
                  "fps": stats.get("fps", 0.0), "view_dropped": 0,
                  "ms": {k: float(v) for k, v in rec.get("timings_ms", {}).items()}}
        T = by_stamp.get(round(float(rec.get("timestamp", 0.0)), 6)) if ok else None
        if camera is not None:
            backend.frame(FrameUpdate(int(rec.get("index", i)), float(rec.get("timestamp", 0.0)), None, None, camera, T,
                                      None, None, status))
    graph = _graph(run / "keyframes.g2o", (stats.get("mapping") or {}).get("edges", []))
    if graph is not None:
        backend.graph(graph)
    pts, cols = _map(run / "map.ply")
    plan = np.asarray(cv2.imread(str(run / "floorplan.png")), np.uint8) if (run / "floorplan.png").is_file() else None
    ate = ((stats.get("evaluation") or {}).get("ate") or {})
    backend.final(FinalUpdate(_poses(run / "trajectory.txt"), pts, cols,
                              {"frames": stats.get("frames"), "tracked": stats.get("tracked"), "lost": stats.get("lost"),
                               "evaluation": ate, "finished": True}, plan, _mesh(run / "mesh.ply", say)))
