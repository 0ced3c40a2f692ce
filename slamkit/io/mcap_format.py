"""slamkit's MCAP recording format, written with the foxglove protobuf schemas (docs/recording_format.md).

Topics: ``/camera/color`` (CompressedImage jpeg/png), ``/camera/depth`` (16-bit PNG CompressedImage or 16UC1
RawImage, in the sensor's unit: ``depth_scale`` per metre in the metadata), ``/camera/calibration``
(CameraCalibration), ``/ground_truth`` (FrameTransform world -> camera_gt). The ``slamkit`` metadata record,
written before the first message, names the source, slamkit's version and the depth scale, so depth
round-trips bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from .._version import __version__
from ..core.camera import check_camera
from ..core.errors import SourceError
from ..core.geometry import quat_xyzw_from_rotation
from ..core.types import KINECT_DEPTH_NOISE, CameraModel, RGBDFrame, StampedPose

__all__ = ["CALIBRATION_TOPIC", "COLOR_TOPIC", "DEPTH_TOPIC", "GT_TOPIC", "McapRecorder", "camera_from_calibration",
           "write_mcap"]

COLOR_TOPIC = "/camera/color"
DEPTH_TOPIC = "/camera/depth"
CALIBRATION_TOPIC = "/camera/calibration"
GT_TOPIC = "/ground_truth"
CAMERA_FRAME = "camera"


def _stamp(msg_ts: Any, t: float) -> None:
    sec = int(np.floor(t))
    msg_ts.seconds = sec
    msg_ts.nanos = round((t - sec) * 1e9) % 1_000_000_000


#: uncompressed bytes per chunk: about one VGA frame (colour and depth)
CHUNK_BYTES = 256 * 1024


def _ns(t: float) -> int:
    return round(t * 1e9)


class McapRecorder:
    """Streams frames into an MCAP file (bounded memory; the file is valid after ``close``)."""

    def __init__(
        self,
        path: Path,
        color_format: Literal["jpeg", "png"] = "jpeg",
        depth_format: Literal["png", "raw"] = "raw",
        jpeg_quality: int = 90,
        source_name: str = "",
        depth_latency_s: float | None = None,
    ) -> None:
        from mcap_protobuf.writer import Writer

        self.path = Path(path)
        self._fh = open(self.path, "wb")
        # small chunks: a damaged chunk costs the frame or two in it, not the recording's first megabyte
        self._writer: Any = Writer(self._fh, chunk_size=CHUNK_BYTES)
        self.color_format, self.depth_format, self.jpeg_quality = color_format, depth_format, jpeg_quality
        self._meta = {"slamkit_version": __version__, "source": source_name, "color_format": color_format,
                      "depth_format": depth_format,
                      **({"depth_latency_s": repr(float(depth_latency_s))} if depth_latency_s is not None else {})}
        self._meta_written = False
        self.frames = 0
        self.bytes_color = 0
        self.bytes_depth = 0

    def _write_metadata(self, camera: CameraModel) -> None:
        if not self._meta_written:
            self._writer._writer.add_metadata("slamkit", {**self._meta, "depth_scale": repr(float(camera.depth_scale)),
                                                          "depth_readout_s": repr(float(camera.depth_readout_s)),
                                                          "disparity_gradient": " ".join(map(repr, camera.disparity_gradient)),
                                                          "depth_noise": " ".join(map(repr, camera.depth_noise))})
            self._meta_written = True

    def write_frame(self, frame: RGBDFrame) -> None:
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        self._write_metadata(frame.camera)
        t = frame.timestamp
        t_color, t_depth = frame.stamps  # each image keeps its own stamp
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.color_format == "jpeg" else []
        ok, buf = cv2.imencode(".jpg" if self.color_format == "jpeg" else ".png", frame.color, params)
        if not ok:
            raise SourceError(f"frame {frame.index}: colour could not be encoded as {self.color_format}")
        color = CompressedImage(frame_id=CAMERA_FRAME, format=self.color_format, data=buf.tobytes())
        _stamp(color.timestamp, t_color)
        self._writer.write_message(COLOR_TOPIC, color, log_time=_ns(t_color), publish_time=_ns(t_color))
        self.bytes_color += len(color.data)
        mm = np.clip(np.round(frame.depth_m.astype(np.float64) * frame.camera.depth_scale), 0, 65535).astype(np.uint16)
        if self.depth_format == "png":
            ok, buf = cv2.imencode(".png", mm)
            depth: Any = CompressedImage(frame_id=CAMERA_FRAME, format="png", data=buf.tobytes())
        else:
            depth = RawImage(frame_id=CAMERA_FRAME, width=mm.shape[1], height=mm.shape[0], encoding="16UC1",
                             step=mm.shape[1] * 2, data=mm.tobytes())
        _stamp(depth.timestamp, t_depth)
        self._writer.write_message(DEPTH_TOPIC, depth, log_time=_ns(t_depth), publish_time=_ns(t_depth))
        self.bytes_depth += len(depth.data)
        cam = frame.camera
        dist = list(cam.distortion) + [0.0] * (5 - len(cam.distortion)) if cam.has_distortion else [0.0] * 5
        K = cam.K
        calib = CameraCalibration(
            frame_id=CAMERA_FRAME, width=cam.width, height=cam.height, distortion_model="plumb_bob", D=dist,
            K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
            P=np.concatenate([K, np.zeros((3, 1))], axis=1).ravel().tolist(),
        )
        _stamp(calib.timestamp, t)
        self._writer.write_message(CALIBRATION_TOPIC, calib, log_time=_ns(t), publish_time=_ns(t))
        self.frames += 1

    def write_ground_truth(self, poses: Iterable[StampedPose], topic: str = GT_TOPIC, child: str = "camera_gt") -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        for p in poses:
            msg = FrameTransform(parent_frame_id="world", child_frame_id=child)
            _stamp(msg.timestamp, p.timestamp)
            t = p.T_world_cam[:3, 3]
            q = quat_xyzw_from_rotation(p.T_world_cam[:3, :3])
            msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in t)
            msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = (float(v) for v in q)
            self._writer.write_message(topic, msg, log_time=_ns(p.timestamp), publish_time=_ns(p.timestamp))

    def close(self) -> None:
        if not self._fh.closed:
            self._writer.finish()
            self._fh.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_mcap(
    frames: Iterable[RGBDFrame], out: Path, ground_truth: list[StampedPose] | None = None, **options: Any
) -> McapRecorder:
    """Record frames (and ground truth) into ``out``; the file is closed properly even on Ctrl-C."""
    rec = McapRecorder(out, **options)
    try:
        if ground_truth:  # first, so that a reader streaming the file has it before the frames
            rec.write_ground_truth(ground_truth)
        for frame in frames:
            rec.write_frame(frame)
    finally:
        rec.close()
    return rec


def camera_from_calibration(
    msg: Any, depth_scale: float = 1000.0, depth_readout_s: float = 0.0, disparity_gradient: tuple[float, float] = (0.0, 0.0),
    where: str = "camera calibration", depth_noise: tuple[float, float, float] = KINECT_DEPTH_NOISE,
) -> CameraModel:
    """The camera of a foxglove CameraCalibration or a ROS CameraInfo message; a calibration that cannot be a
    camera's (K all zeros: an uncalibrated driver) is a SourceError naming ``where``."""
    K = [float(k) for k in (msg.K if hasattr(msg, "K") else msg.k)]
    D = [float(d) for d in (msg.D if hasattr(msg, "D") else msg.d)]
    if len(K) != 9:
        raise SourceError(f"{where}: K has {len(K)} values, not 9")
    dist = tuple(D) if any(D) else ()
    cam = CameraModel(int(msg.width), int(msg.height), K[0], K[4], K[2], K[5], dist, depth_scale, depth_readout_s,
                      disparity_gradient, depth_noise)
    return check_camera(cam, f"{where} (K = {K})", SourceError, remedy="set source.camera to a camera file")
