"""A Rerun view: the same content as the Foxglove view, logged with ``rerun-sdk`` on the ``frame`` timeline (and
``time``, the recording's stamps). As Rerun's scripts do: spawn the viewer where there is a display, ``serve`` the
web viewer, or ``save`` an .rrd file headless.

Entities: ``world/camera`` (pose, pinhole) with ``image`` (colour, JPEG), ``depth``, ``keypoints`` and ``inliers``;
``world/odometry`` and ``world/trajectory``; ``world/graph/KIND``; ``world/map``; ``world/ground_truth`` (aligned at
the first frame); ``floorplan``; ``status/...`` scalars (milliseconds per stage, fps, counts); ``log``."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

import cv2
import numpy as np

from ..core.errors import ConfigError
from ..core.evaluation import map_in_ground_truth
from ..core.geometry import se3_inverse
from .scene import EDGE_COLORS, FinalUpdate, FrameUpdate, GraphUpdate, KeyframeUpdate, MeshUpdate, StartUpdate, fused_map

__all__ = ["RerunBackend", "blueprint"]

MAP_VOXEL_M = 0.02


def _rr() -> Any:
    try:
        import rerun
    except ImportError:
        raise ConfigError("--view rerun needs rerun-sdk: pip install 'slamkit[view]'") from None
    return rerun


class RerunBackend:
    """Logs a view to Rerun: ``save`` a file, ``serve`` the web viewer (on ``host``), or spawn the viewer (the
    default where there is a display; None: decide from $DISPLAY / $WAYLAND_DISPLAY)."""

    def __init__(self, save: str | None = None, serve: bool = False, spawn: bool | None = None,
                 host: str = "127.0.0.1", port: int = 9090) -> None:
        rr = self.rr = _rr()
        self.rec = rr.RecordingStream("slamkit")
        self.mode = "save" if save else "serve" if serve else "spawn"
        if self.mode == "spawn" and spawn is None:
            spawn = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        if self.mode == "spawn" and not spawn:
            raise ConfigError("--view rerun: no display here; --save FILE.rrd (then rerun FILE.rrd elsewhere) or "
                              "--serve the web viewer")
        try:
            if save:
                self.rec.save(save)
                self._where = f"Rerun recording into {save} (open it with: rerun {save})"
            elif serve:
                self._where = self._serve(host, port)
            else:
                self.rec.spawn()
                self._where = "Rerun viewer spawned"
        except ConfigError:
            raise
        except Exception as exc:  # a file that cannot be written, a port in use, no viewer binary
            raise ConfigError(f"--view rerun: {exc}") from None
        self._clouds: dict[int, tuple[Any, Any]] = {}
        self._poses: dict[int, Any] = {}
        self._odometry: list[Any] = []
        self._gt: list[Any] = []
        self._camera_logged = False
        self._lines_at = 0.0
        self.rec.send_blueprint(blueprint())

    def _serve(self, host: str, port: int) -> str:
        """The web viewer and its data server from the ``rerun`` command (the SDK's own server binds every
        interface, rerun-io/rerun#5882; the command binds ``host``), this recording streamed into it."""
        grpc_port = port + 1
        exe = Path(sys.executable).with_name("rerun")
        cmd = [str(exe) if exe.exists() else "rerun", "--serve-web", "--bind", host, "--web-viewer-port", str(port),
               "--port", str(grpc_port), "--expect-data-soon"]
        try:
            self._server: subprocess.Popen[bytes] | None = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except OSError as exc:
            raise ConfigError(f"--view rerun --serve: cannot start the rerun command ({exc})") from None
        near = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if self._server.poll() is not None:
                raise ConfigError(f"--view rerun --serve: the rerun command ended (ports {port} and {grpc_port} in "
                                  "use?); choose another --port")
            with socket.socket() as s:
                if s.connect_ex((near, grpc_port)) == 0:
                    break
            time.sleep(0.2)
        url = f"rerun+http://{near}:{grpc_port}/proxy"
        self.rec.connect_grpc(url)
        return f"Rerun web viewer on http://{near}:{port}/?url={quote(url, safe='')}"

    def where(self) -> str:
        return self._where

    def serving(self) -> bool:
        return self.mode != "save"

    def republish(self) -> None:
        """Nothing to do: a Rerun viewer keeps what it was sent."""

    def _time(self, index: int, stamp: float) -> None:
        self.rec.set_time("frame", sequence=index)
        self.rec.set_time("time", timestamp=stamp)

    def start(self, u: StartUpdate) -> None:
        rr = self.rr
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)  # slamkit's map frame: the first camera's
        self._gt = u.ground_truth or []

    def frame(self, u: FrameUpdate) -> None:
        rr, rec = self.rr, self.rec
        self._time(u.index, u.stamp)
        cam = u.camera
        if not self._camera_logged:
            rec.log("world/camera/image", rr.Pinhole(focal_length=[cam.fx, cam.fy], principal_point=[cam.cx, cam.cy],
                                                     width=cam.width, height=cam.height), static=True)
            self._camera_logged = True
            if self._gt:
                self._ground_truth(u.stamp)
        if u.color is not None:
            _, buf = cv2.imencode(".jpg", u.color, [cv2.IMWRITE_JPEG_QUALITY, 85])
            rec.log("world/camera/image/rgb", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))
        if u.depth_m is not None:
            rec.log("world/camera/image/depth", rr.DepthImage(np.clip(u.depth_m * 1000, 0, 65535).astype(np.uint16),
                                                              meter=1000.0))
        for name, pts, color in (("keypoints", u.keypoints, (60, 230, 60)), ("inliers", u.inliers, (255, 50, 50))):
            if pts is not None:
                rec.log(f"world/camera/image/{name}", rr.Points2D(pts, colors=color, radii=2.0))
        if u.T_world_cam is not None:
            T = u.T_world_cam
            rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self._odometry.append(T[:3, 3].copy())
            if len(self._odometry) > 1 and time.monotonic() - self._lines_at >= 1.0:  # it grows with the run
                self._lines_at = time.monotonic()
                rec.log("world/odometry", rr.LineStrips3D([np.array(self._odometry)], colors=(150, 150, 150)))
        s = u.status
        for k, v in s.get("ms", {}).items():
            rec.log(f"status/ms/{k}", rr.Scalars(v))
        for k in ("fps", "tracked", "lost", "keyframes", "loop_closures", "view_dropped"):
            rec.log(f"status/{k}", rr.Scalars(float(s[k])))

    def keyframe(self, u: KeyframeUpdate) -> None:
        self._clouds[u.kf_id] = (u.points, u.colors)
        self._poses.setdefault(u.kf_id, u.T_world_kf)
        self._map()

    def graph(self, u: GraphUpdate) -> None:
        rr = self.rr
        self._poses.update(u.poses)
        for kind, rgba in EDGE_COLORS.items():
            segs = [np.array([u.poses[a][:3, 3], u.poses[b][:3, 3]]) for a, b, k in u.edges
                    if k == kind and a in u.poses and b in u.poses]
            if segs:
                self.rec.log(f"world/graph/{kind}", rr.LineStrips3D(segs, colors=[int(c * 255) for c in rgba]))
        kf = np.array([self._poses[k][:3, 3] for k in sorted(self._poses)])
        if len(kf) > 1:
            self.rec.log("world/trajectory", rr.LineStrips3D([kf], colors=(30, 200, 80)))
        self._map()

    def _map(self, points: Any = None, colors: Any = None) -> None:
        if points is None:
            points, colors = fused_map(self._clouds, self._poses, MAP_VOXEL_M)
        self.rec.log("world/map", self.rr.Points3D(points, colors=colors, radii=0.005))

    def mesh(self, u: MeshUpdate) -> None:
        self.rec.log("world/surface", self.rr.Mesh3D(vertex_positions=u.vertices, triangle_indices=u.triangles,
                                                     vertex_colors=u.colors))

    def _ground_truth(self, stamp: float) -> None:
        T_world_map = map_in_ground_truth(self._gt, stamp)
        if T_world_map is None:
            return
        T_map_world = se3_inverse(T_world_map)
        pts = np.array([T_map_world[:3, :3] @ p.T_world_cam[:3, 3] + T_map_world[:3, 3] for p in self._gt])
        self.rec.log("world/ground_truth", self.rr.LineStrips3D([pts], colors=(50, 100, 255)), static=True)

    def final(self, u: FinalUpdate) -> None:
        rr = self.rr
        if len(self._odometry) > 1:
            self.rec.log("world/odometry", rr.LineStrips3D([np.array(self._odometry)], colors=(150, 150, 150)))
        if u.trajectory:
            self.rec.log("world/trajectory", rr.LineStrips3D([np.array([T[:3, 3] for _, T in u.trajectory])],
                                                             colors=(30, 200, 80)))
        if len(u.map_points):
            self._map(u.map_points, u.map_colors)
        if u.mesh is not None:
            self.mesh(u.mesh)
        if u.floorplan is not None:
            self.rec.log("floorplan", rr.Image(u.floorplan[..., ::-1] if u.floorplan.ndim == 3 else u.floorplan))

    def log(self, level: str, text: str, stamp: float) -> None:
        lvl = {"info": "INFO", "warning": "WARN", "error": "ERROR"}.get(level, "INFO")
        self.rec.log("log", self.rr.TextLog(text, level=lvl))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        server = getattr(self, "_server", None)
        if server is not None:
            server.terminate()
            server.wait(timeout=10)


def blueprint() -> Any:
    """The viewer's layout: the 3D scene in slamkit's map frame, the camera image with its keypoints and inliers,
    the depth, milliseconds per stage over time, the floor plan and the log."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(rrb.Spatial3DView(name="map", origin="world"),
                     rrb.Horizontal(rrb.TextLogView(name="log", origin="log"),
                                    rrb.Spatial2DView(name="floor plan", origin="floorplan")), row_shares=[3, 1]),
        rrb.Vertical(rrb.Spatial2DView(name="colour, keypoints, inliers", origin="world/camera/image",
                                       contents=["$origin/rgb", "$origin/keypoints", "$origin/inliers"]),
                     rrb.Spatial2DView(name="depth", origin="world/camera/image", contents=["$origin/depth"]),
                     rrb.TimeSeriesView(name="ms per stage", origin="status/ms"),
                     rrb.TimeSeriesView(name="counts", origin="status", contents=["$origin/tracked", "$origin/lost",
                                                                                    "$origin/keyframes"])),
        column_shares=[3, 2]), collapse_panels=True)
