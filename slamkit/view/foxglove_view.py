"""A Foxglove live view: a WebSocket server in this process (``foxglove-sdk``), with the foxglove schemas slamkit's
recordings use. Open https://app.foxglove.dev (or Foxglove desktop), "Open connection", ``ws://HOST:PORT``, and
import ``docs/assets/foxglove_layout.json``.

Topics: ``/camera/color`` (CompressedImage), ``/camera/annotations`` (ImageAnnotations: keypoints, RANSAC
inliers), ``/camera/depth`` (RawImage, 16UC1 millimetres, half resolution), ``/tf`` (FrameTransforms), ``/trajectory`` (SceneUpdate:
the optimized trajectory and the raw odometry), ``/graph`` (SceneUpdate: the keyframe graph, an edge colour per
kind), ``/map`` (PointCloud), ``/surface`` (SceneUpdate: the mesh as a binary glTF model, where the run has a surface),
``/ground_truth`` (SceneUpdate, in ``world``), ``/floorplan`` (CompressedImage, at
the end), ``/status`` (JSON), ``/log`` (Log)."""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

from ..core.errors import ConfigError
from ..core.evaluation import map_in_ground_truth
from ..core.geometry import quat_xyzw_from_rotation
from .gltf import MEDIA_TYPE, glb
from .scene import (
    CAMERA_FRAME,
    EDGE_COLORS,
    MAP_FRAME,
    WORLD_FRAME,
    FinalUpdate,
    FrameUpdate,
    GraphUpdate,
    KeyframeUpdate,
    MeshUpdate,
    StartUpdate,
    fused_map,
)

__all__ = ["FoxgloveBackend"]

MAP_VOXEL_M = 0.02
MAP_EVERY_S = 1.0  # the map and the trajectories are republished at most this often (they grow with the run)
MAX_ANNOTATIONS = 500  # keypoints drawn per frame at most (evenly chosen): a picture, not the data


def _fox() -> Any:
    try:
        import foxglove
    except ImportError:
        raise ConfigError("--view foxglove needs foxglove-sdk: pip install 'slamkit[view]'") from None
    return foxglove


def _ts(stamp: float) -> Any:
    from foxglove.messages import Timestamp

    sec = int(np.floor(stamp))
    return Timestamp(sec, min(round((stamp - sec) * 1e9), 999_999_999))


def _pose(T: Any) -> Any:
    from foxglove.messages import Pose, Quaternion, Vector3

    q = quat_xyzw_from_rotation(T[:3, :3])
    return Pose(position=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def _transform(parent: str, child: str, T: Any, stamp: float) -> Any:
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    q = quat_xyzw_from_rotation(T[:3, :3])
    return FrameTransform(timestamp=_ts(stamp), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                          rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def _line(points: Any, rgba: tuple[float, float, float, float], strip: bool = True, thickness: float = 2.0) -> Any:
    from foxglove.messages import Color, LinePrimitive, LinePrimitiveLineType, Point3

    return LinePrimitive(type=LinePrimitiveLineType.LineStrip if strip else LinePrimitiveLineType.LineList,
                         thickness=thickness, scale_invariant=True, color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                         points=[Point3(x=x, y=y, z=z) for x, y, z in np.asarray(points, float).reshape(-1, 3).tolist()])


class FoxgloveBackend:
    """Serves a view on ``ws://host:port`` (127.0.0.1 unless told otherwise)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        fox = _fox()
        from foxglove import channels as ch

        self.context = fox.Context()
        try:
            self.server = fox.start_server(name="slamkit", host=host, port=port, context=self.context)
        except Exception as exc:  # a port in use, an address not on this machine
            raise ConfigError(f"--view foxglove: cannot serve on {host}:{port} ({exc}); choose another --port") from None
        c = self.context
        self.color = ch.CompressedImageChannel("/camera/color", context=c)
        self.annotations = ch.ImageAnnotationsChannel("/camera/annotations", context=c)
        self.depth = ch.RawImageChannel("/camera/depth", context=c)
        self.tf = ch.FrameTransformsChannel("/tf", context=c)
        self.trajectory = ch.SceneUpdateChannel("/trajectory", context=c)
        self.graph_ch = ch.SceneUpdateChannel("/graph", context=c)
        self.map = ch.PointCloudChannel("/map", context=c)
        self.surface = ch.SceneUpdateChannel("/surface", context=c)
        self.gt = ch.SceneUpdateChannel("/ground_truth", context=c)
        self.plan = ch.CompressedImageChannel("/floorplan", context=c)
        self.status = fox.Channel("/status", message_encoding="json", context=c)
        self.logs = ch.LogChannel("/log", context=c)
        self.host, self.port = host, self.server.port
        self._clouds: dict[int, tuple[Any, Any]] = {}
        self._kf_poses: dict[int, Any] = {}
        self._odometry: list[Any] = []
        self._stamp = 0.0
        self._map_at = 0.0
        self._lines_at = 0.0
        self._world_map: Any = None
        self._gt: list[Any] = []
        self._state: dict[str, tuple[Any, Any]] = {}  # the latest message per piece of state, for late clients

    def where(self) -> str:
        return (f"Foxglove on ws://{self.host}:{self.port} (app.foxglove.dev or Foxglove desktop: Open connection; "
                "layout docs/assets/foxglove_layout.json)")

    def serving(self) -> bool:
        return True

    def start(self, u: StartUpdate) -> None:
        self._gt = u.ground_truth or []

    def frame(self, u: FrameUpdate) -> None:
        from foxglove.messages import CompressedImage, RawImage

        self._stamp, t, ns = u.stamp, _ts(u.stamp), int(u.stamp * 1e9)
        if self._world_map is None and self._gt:
            self._world_map = map_in_ground_truth(self._gt, u.stamp)
            self._ground_truth()
        if u.color is not None and self.color.has_sinks():
            _, buf = cv2.imencode(".jpg", u.color, [cv2.IMWRITE_JPEG_QUALITY, 85])
            self.color.log(CompressedImage(timestamp=t, frame_id=CAMERA_FRAME, format="jpeg", data=buf.tobytes()), log_time=ns)
        if self.annotations.has_sinks():
            self.annotations.log(self._annotations(u), log_time=ns)
        if u.depth_m is not None and self.depth.has_sinks():
            # every other row and column: a quarter of the bytes, as much as a viewer shows
            mm = np.clip(u.depth_m[::2, ::2] * 1000.0, 0, 65535).astype(np.uint16)
            self.depth.log(RawImage(timestamp=t, frame_id=CAMERA_FRAME, width=mm.shape[1], height=mm.shape[0],
                                    encoding="16UC1", step=mm.shape[1] * 2, data=mm.tobytes()), log_time=ns)
        if u.T_world_cam is not None:
            self._odometry.append(u.T_world_cam[:3, 3].copy())
            self._tf([(MAP_FRAME, CAMERA_FRAME, u.T_world_cam)], u.stamp)
            if time.monotonic() - self._lines_at >= MAP_EVERY_S:
                self._lines()
        self.status.log(u.status, log_time=ns)

    def _annotations(self, u: FrameUpdate) -> Any:
        from foxglove.messages import Color, ImageAnnotations, Point2, PointsAnnotation, PointsAnnotationType

        out = []
        for pts, rgba, size in ((u.keypoints, (0.2, 0.9, 0.2, 1.0), 3.0), (u.inliers, (1.0, 0.2, 0.2, 1.0), 5.0)):
            if pts is not None and len(pts):
                if len(pts) > MAX_ANNOTATIONS:
                    pts = pts[np.linspace(0, len(pts) - 1, MAX_ANNOTATIONS).astype(int)]
                out.append(PointsAnnotation(timestamp=_ts(u.stamp), type=PointsAnnotationType.Points, thickness=size,
                                            outline_color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                                            points=[Point2(x=x, y=y) for x, y in pts.tolist()]))
        return ImageAnnotations(points=out)

    def _keep(self, name: str, channel: Any, msg: Any) -> None:
        """Log ``msg`` and keep it as the latest ``name``: ``republish`` sends it again to clients that came late."""
        self._state[name] = (channel, msg)
        channel.log(msg, log_time=int(self._stamp * 1e9))

    def republish(self) -> None:
        for channel, msg in list(self._state.values()):
            channel.log(msg, log_time=int(self._stamp * 1e9))

    def _tf(self, pairs: list[tuple[str, str, Any]], stamp: float, name: str = "tf/camera") -> None:
        from foxglove.messages import FrameTransforms

        self._keep(name, self.tf, FrameTransforms(transforms=[_transform(p, c, T, stamp) for p, c, T in pairs]))

    def keyframe(self, u: KeyframeUpdate) -> None:
        self._clouds[u.kf_id] = (u.points, u.colors)
        self._kf_poses.setdefault(u.kf_id, u.T_world_kf)
        self._publish_map(force=len(self._clouds) == 1)

    def graph(self, u: GraphUpdate) -> None:
        from foxglove.messages import SceneEntity, SceneUpdate

        self._kf_poses.update(u.poses)
        self._tf([(MAP_FRAME, f"keyframe_{k}", T) for k, T in sorted(u.poses.items())], self._stamp, "tf/keyframes")
        lines = []
        for kind, rgba in EDGE_COLORS.items():
            pts = [p for a, b, k in u.edges if k == kind and a in u.poses and b in u.poses
                   for p in (u.poses[a][:3, 3], u.poses[b][:3, 3])]
            if pts:
                lines.append(_line(pts, rgba, strip=False, thickness=3.0 if kind != "odometry" else 1.5))
        self._keep("graph", self.graph_ch, SceneUpdate(entities=[SceneEntity(timestamp=_ts(self._stamp), frame_id=MAP_FRAME,
                                                                             id="graph", lines=lines)]))
        self._lines()
        self._publish_map()

    def _lines(self, optimized: list[Any] | None = None) -> None:
        from foxglove.messages import SceneEntity, SceneUpdate

        self._lines_at = time.monotonic()
        kf = [self._kf_poses[k][:3, 3] for k in sorted(self._kf_poses)]
        entities = [SceneEntity(timestamp=_ts(self._stamp), frame_id=MAP_FRAME, id="odometry",
                                lines=[_line(self._odometry, (0.6, 0.6, 0.6, 1.0))] if len(self._odometry) > 1 else []),
                    SceneEntity(timestamp=_ts(self._stamp), frame_id=MAP_FRAME, id="optimized",
                                lines=[_line(optimized if optimized is not None else kf, (0.1, 0.8, 0.3, 1.0))]
                                if len(optimized or kf) > 1 else [])]
        self._keep("trajectory", self.trajectory, SceneUpdate(entities=entities))

    def _publish_map(self, force: bool = False, points: Any = None, colors: Any = None) -> None:
        from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud

        now = time.monotonic()
        if points is None:
            if not force and now - self._map_at < MAP_EVERY_S:
                return
            points, colors = fused_map(self._clouds, self._kf_poses, MAP_VOXEL_M)
        self._map_at = now
        packed = np.zeros(len(points), dtype=[("xyz", np.float32, 3), ("rgba", np.uint8, 4)])
        packed["xyz"] = points
        packed["rgba"][:, :3] = colors
        packed["rgba"][:, 3] = 255
        f32, u8 = PackedElementFieldNumericType.Float32, PackedElementFieldNumericType.Uint8
        fields = [PackedElementField(name=n, offset=o, type=f32) for n, o in (("x", 0), ("y", 4), ("z", 8))]
        fields += [PackedElementField(name=n, offset=o, type=u8) for n, o in (("red", 12), ("green", 13), ("blue", 14),
                                                                             ("alpha", 15))]
        self._keep("map", self.map, PointCloud(timestamp=_ts(self._stamp), frame_id=MAP_FRAME, pose=_pose(np.eye(4)),
                                               point_stride=16, fields=fields, data=packed.tobytes()))

    def mesh(self, u: MeshUpdate) -> None:
        from foxglove.messages import ModelPrimitive, SceneEntity, SceneUpdate, Vector3

        model = ModelPrimitive(pose=_pose(np.eye(4)), scale=Vector3(x=1.0, y=1.0, z=1.0), media_type=MEDIA_TYPE,
                               data=glb(u.vertices, u.triangles, u.colors))
        self._keep("surface", self.surface, SceneUpdate(entities=[SceneEntity(
            timestamp=_ts(self._stamp), frame_id=MAP_FRAME, id="surface", models=[model])]))

    def _ground_truth(self) -> None:
        from foxglove.messages import SceneEntity, SceneUpdate

        if self._world_map is not None:
            self._tf([(WORLD_FRAME, MAP_FRAME, self._world_map)], self._stamp, "tf/world")
        pts = [p.T_world_cam[:3, 3] for p in self._gt]
        self._keep("ground_truth", self.gt, SceneUpdate(entities=[SceneEntity(
            timestamp=_ts(self._stamp), frame_id=WORLD_FRAME, id="ground_truth", lines=[_line(pts, (0.2, 0.4, 1.0, 1.0))])]))

    def final(self, u: FinalUpdate) -> None:
        from foxglove.messages import CompressedImage

        self._lines([T[:3, 3] for _, T in u.trajectory])
        if u.trajectory:
            self._tf([(MAP_FRAME, CAMERA_FRAME, u.trajectory[-1][1])], self._stamp)
        if len(u.map_points):
            self._publish_map(points=u.map_points, colors=u.map_colors)
        if u.mesh is not None:
            self.mesh(u.mesh)
        if u.floorplan is not None:
            _, buf = cv2.imencode(".png", u.floorplan)
            self._keep("floorplan", self.plan, CompressedImage(timestamp=_ts(self._stamp), frame_id="floorplan",
                                                               format="png", data=buf.tobytes()))
        self._keep("status", self.status, u.status)

    def log(self, level: str, text: str, stamp: float) -> None:
        from foxglove.messages import Log, LogLevel

        lvl = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}.get(level, LogLevel.Info)
        self.logs.log(Log(timestamp=_ts(stamp), level=lvl, message=text, name="slamkit"), log_time=int(stamp * 1e9))

    def close(self) -> None:
        self.server.stop()


def layout_json() -> str:
    """A Foxglove layout for the view (docs/assets/foxglove_layout.json): the 3D scene in slamkit's map frame (map,
    trajectories, keyframe graph, ground truth), the colour image with its keypoints and inliers, the depth image,
    milliseconds per stage over time, the status and the log."""
    import foxglove.layouts as fl

    topics: dict[str, Any] = {t: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                              for t in ("/trajectory", "/graph", "/ground_truth", "/surface")}
    topics["/map"] = fl.BaseRendererPointCloudTopicSettings(visible=True, point_size=3.0)
    scene = fl.ThreeDeePanel(title="map", config=fl.ThreeDeeConfig(follow_tf=MAP_FRAME, topics=topics))
    color = fl.ImagePanel(title="colour, keypoints (green) and inliers (red)", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic="/camera/color", annotations={
            "/camera/annotations": fl.ImageAnnotationSettings(visible=True)})))
    depth = fl.ImagePanel(title="depth", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic="/camera/depth", color_mode="colormap", color_map="turbo")))
    stages = ("features", "estimation", "icp", "total")
    plot = fl.PlotPanel(title="ms per stage", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/status.ms.{s}") for s in stages]))
    status = fl.RawMessagesPanel(title="status", config=fl.RawMessagesConfig(topic_path="/status"))
    log = fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render="/log"))
    right = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=color), fl.SplitItem(content=depth),
                                                         fl.SplitItem(content=plot)])
    bottom = fl.SplitContainer(direction="row", items=[fl.SplitItem(content=status), fl.SplitItem(content=log)])
    left = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=3, content=scene),
                                                        fl.SplitItem(content=bottom)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=left), fl.SplitItem(content=right)])).to_json()
