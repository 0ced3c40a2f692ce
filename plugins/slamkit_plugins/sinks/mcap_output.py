"""Run outputs as MCAP (foxglove schemas), to open in Foxglove beside the run's recording.

Frames: ``slamkit_map`` is slamkit's map frame (the first camera's), ``camera`` the tracked camera, ``keyframe_N``
each keyframe; the recording's ``world`` (its ground truth's frame) holds ``slamkit_map`` where the ground truth
was at the run's first frame. Topics: ``/slamkit/pose`` (FrameTransform slamkit_map -> camera, the odometry, every
tracked frame), ``/slamkit/keyframes`` (FrameTransform slamkit_map -> keyframe_N: when the keyframe is made, and
again at the end where the pose graph put it), ``/slamkit/keyframe_cloud`` (PointCloud in keyframe_N, so that it
moves with its keyframe), and at the end ``/slamkit/trajectory`` (PosesInFrame: the optimized trajectory) and
``/slamkit/alignment`` (FrameTransform world -> slamkit_map, when the recording has ground truth)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, field_validator

from slamkit.plugin import PluginConfig, PluginRegistry, RGBDFrame, Sink, StampedPose, frame_points, hookimpl
from slamkit.plugin.sources import quat_xyzw_from_rotation

F64 = NDArray[np.float64]
MAP_FRAME = "slamkit_map"


def _stamp(msg: Any, ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = ns // 10**9, ns % 10**9


def _set_pose(translation: Any, rotation: Any, T: F64) -> None:
    t, q = T[:3, 3], quat_xyzw_from_rotation(T[:3, :3])
    translation.x, translation.y, translation.z = (float(v) for v in t)
    rotation.x, rotation.y, rotation.z, rotation.w = (float(v) for v in q)


class McapOutputConfig(PluginConfig):
    file: str = Field("run.mcap", description="file name inside the run folder")

    @field_validator("file")
    @classmethod
    def _inside_the_run(cls, name: str) -> str:
        if not name or Path(name).name != name or name in (".", ".."):
            raise ValueError(f"{name!r} is not a plain file name: a sink writes inside the run folder only")
        return name
    cloud_voxel_m: float = Field(0.03, gt=0, description="voxel size of the keyframe clouds")
    clouds: bool = Field(True, description="write a PointCloud per keyframe")


class McapOutput(Sink[McapOutputConfig]):
    """Writes run.mcap in the run folder (topics and frames in the module's docstring)."""

    name = "mcap_output"

    def open(self, run_dir: Path) -> None:
        from mcap_protobuf.writer import Writer

        self._fh = open(Path(run_dir) / self.config.file, "wb")
        self._writer: Any = Writer(self._fh)

    def write(self, frame: RGBDFrame, T_world_cam: NDArray[np.float64] | None, record: dict[str, Any]) -> None:
        if T_world_cam is None:
            return
        ns = round(frame.timestamp * 1e9)
        self._last_ns = ns
        self._transform("/slamkit/pose", MAP_FRAME, "camera", T_world_cam, ns)
        if record.get("new_keyframe"):
            kf = int(record["new_keyframe_id"])
            self._transform("/slamkit/keyframes", MAP_FRAME, f"keyframe_{kf}", T_world_cam, ns)
            if self.config.clouds:
                self._write_cloud(frame, kf, ns)

    def _transform(self, topic: str, parent: str, child: str, T: F64, ns: int) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
        _stamp(msg, ns)
        _set_pose(msg.translation, msg.rotation, T)
        self._writer.write_message(topic, msg, log_time=ns, publish_time=ns)

    def _write_cloud(self, frame: RGBDFrame, kf: int, ns: int) -> None:
        import small_gicp
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

        pts, _ = frame_points(frame, 2, 0.0, 4.5)
        cloud = small_gicp.voxelgrid_sampling(pts.astype(np.float64), self.config.cloud_voxel_m, 1)
        local = np.asarray(cloud.points())[:, :3].astype(np.float32)
        fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32) for i, n in enumerate("xyz")]
        msg = PointCloud(frame_id=f"keyframe_{kf}", point_stride=12, fields=fields, data=local.tobytes())
        _stamp(msg, ns)
        msg.pose.orientation.w = 1.0
        self._writer.write_message("/slamkit/keyframe_cloud", msg, log_time=ns, publish_time=ns)

    def finish(self, trajectory: list[StampedPose], keyframe_poses: dict[int, F64], T_world_map: F64 | None) -> None:
        from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame

        ns = getattr(self, "_last_ns", 0)
        for kf, T in sorted(keyframe_poses.items()):
            self._transform("/slamkit/keyframes", MAP_FRAME, f"keyframe_{kf}", T, ns)
        if trajectory:
            self._transform("/slamkit/pose", MAP_FRAME, "camera", trajectory[-1].T_world_cam, ns)
        msg = PosesInFrame(frame_id=MAP_FRAME)
        _stamp(msg, ns)
        for p in trajectory:
            pose = msg.poses.add()
            _set_pose(pose.position, pose.orientation, p.T_world_cam)
        self._writer.write_message("/slamkit/trajectory", msg, log_time=ns, publish_time=ns)
        if T_world_map is not None:
            self._transform("/slamkit/alignment", "world", MAP_FRAME, T_world_map, ns)

    def close(self) -> None:
        fh = getattr(self, "_fh", None)
        if fh is not None and not fh.closed:
            self._writer.finish()
            fh.close()


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(McapOutput)
