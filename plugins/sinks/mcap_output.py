"""Run outputs as MCAP: estimated poses as FrameTransform, keyframe clouds as PointCloud (foxglove schemas),
so a run can be watched in Foxglove next to its input recording."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, field_validator

from slamkit.plugin import PluginConfig, PluginRegistry, RGBDFrame, Sink, frame_points, hookimpl, quat_xyzw_from_rotation, transform_points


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
    """Writes run.mcap in the run folder: /slamkit/pose (FrameTransform world->camera), /slamkit/keyframe_cloud."""

    name = "mcap_output"

    def open(self, run_dir: Path) -> None:
        from mcap_protobuf.writer import Writer

        self._fh = open(Path(run_dir) / self.config.file, "wb")
        self._writer: Any = Writer(self._fh)

    def write(self, frame: RGBDFrame, T_world_cam: NDArray[np.float64] | None, record: dict[str, Any]) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        if T_world_cam is None:
            return
        ns = round(frame.timestamp * 1e9)
        msg = FrameTransform(parent_frame_id="world", child_frame_id="camera")
        msg.timestamp.seconds, msg.timestamp.nanos = ns // 10**9, ns % 10**9
        t, q = T_world_cam[:3, 3], quat_xyzw_from_rotation(T_world_cam[:3, :3])
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in t)
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = (float(v) for v in q)
        self._writer.write_message("/slamkit/pose", msg, log_time=ns, publish_time=ns)
        if record.get("new_keyframe") and self.config.clouds:
            self._write_cloud(frame, T_world_cam, ns)

    def _write_cloud(self, frame: RGBDFrame, T_world_cam: NDArray[np.float64], ns: int) -> None:
        import small_gicp
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

        pts, _ = frame_points(frame, 2, 0.0, 4.5)
        cloud = small_gicp.voxelgrid_sampling(pts.astype(np.float64), self.config.cloud_voxel_m, 1)
        world = transform_points(T_world_cam, np.asarray(cloud.points())[:, :3]).astype(np.float32)
        fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32) for i, n in enumerate("xyz")]
        cloud = PointCloud(frame_id="world", point_stride=12, fields=fields, data=world.tobytes())
        cloud.timestamp.seconds, cloud.timestamp.nanos = ns // 10**9, ns % 10**9
        cloud.pose.orientation.w = 1.0
        self._writer.write_message("/slamkit/keyframe_cloud", cloud, log_time=ns, publish_time=ns)

    def close(self) -> None:
        fh = getattr(self, "_fh", None)
        if fh is not None and not fh.closed:
            self._writer.finish()
            fh.close()


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(McapOutput)
