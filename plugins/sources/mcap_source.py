"""MCAP recordings: slamkit's own (foxglove protobuf schemas) and ROS 2 bags (sensor_msgs, CDR)."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial.transform import Rotation

from slamkit.plugin import (
    CALIBRATION_TOPIC,
    COLOR_TOPIC,
    DEPTH_TOPIC,
    GT_TOPIC,
    CameraSpec,
    PluginConfig,
    PluginRegistry,
    RGBDFrame,
    Source,
    SourceError,
    StampedPose,
    camera_from_calibration,
    hookimpl,
    resolve_camera,
    resolve_depth_latency,
    resolve_depth_registration,
    se3,
)


def _stamp_s(msg: Any, log_time_ns: int) -> float:
    ts = getattr(msg, "timestamp", None)
    if ts is None:
        ts = getattr(getattr(msg, "header", None), "stamp", None)
        if ts is not None:
            return float(ts.sec + ts.nanosec * 1e-9)
        return log_time_ns * 1e-9
    return float(ts.seconds + ts.nanos * 1e-9)


def decode_color(msg: Any) -> NDArray[np.uint8]:
    fmt = getattr(msg, "format", None)
    if fmt is not None:  # CompressedImage (foxglove or ROS)
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"colour image ({fmt}) cannot be decoded")
        return np.asarray(img, np.uint8)
    enc = msg.encoding.lower()
    h, w = int(msg.height), int(msg.width)
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    step = int(msg.step)
    if enc in ("rgb8", "bgr8"):
        img = buf.reshape(h, step)[:, : w * 3].reshape(h, w, 3)
        return np.ascontiguousarray(img[..., ::-1]) if enc == "rgb8" else img.copy()
    if enc in ("mono8", "8uc1"):
        return np.asarray(cv2.cvtColor(buf.reshape(h, step)[:, :w], cv2.COLOR_GRAY2BGR), np.uint8)
    raise ValueError(f"colour encoding {msg.encoding!r} is not supported (rgb8, bgr8, mono8, jpeg, png)")


def decode_depth_m(msg: Any, units_per_m: float = 1000.0) -> NDArray[np.float32]:
    """Depth in metres from 16UC1/mono16 or 16-bit PNG (``units_per_m``; REP 118: millimetres) or 32FC1 (metres)."""
    fmt = getattr(msg, "format", None)
    if fmt is not None:
        raw = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(f"depth CompressedImage ({fmt}) is not a 16-bit single-channel PNG")
        depth: NDArray[np.float32] = raw.astype(np.float32) * np.float32(1.0 / units_per_m)  # as the TUM source does
        return depth
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    big = bool(getattr(msg, "is_bigendian", False))
    if enc in ("16uc1", "mono16"):
        arr = np.frombuffer(bytes(msg.data), ">u2" if big else "<u2").reshape(h, step // 2)[:, :w]
        return np.asarray(arr.astype(np.float32) * np.float32(1.0 / units_per_m), np.float32)
    if enc == "32fc1":
        arr = np.frombuffer(bytes(msg.data), ">f4" if big else "<f4").reshape(h, step // 4)[:, :w]
        out = arr.astype(np.float32)
        out[~np.isfinite(out)] = 0
        return out
    raise ValueError(f"depth encoding {msg.encoding!r} is not supported (16UC1, mono16, 32FC1, 16-bit PNG)")


class McapConfig(PluginConfig):
    path: Path | None = Field(None, description="the .mcap file (set from RECORDING)")
    color_topic: str | None = Field(None, description=f"default: {COLOR_TOPIC} or the first colour image topic")
    depth_topic: str | None = Field(None, description=f"default: {DEPTH_TOPIC} or the first depth image topic")
    calibration_topic: str | None = Field(None, description=f"default: {CALIBRATION_TOPIC} or a CameraInfo topic")
    ground_truth_topic: str = Field(GT_TOPIC)
    camera: CameraSpec | None = Field(None, description="override the recorded calibration")
    max_dt: float = Field(0.02, gt=0, description="max colour/depth timestamp difference (s)")
    depth_latency_s: float | None = Field(
        None, ge=-0.1, le=0.1, description="depth images were taken this long before their stamps, on the colour "
        "stamps' clock (`slamkit calibrate latency` measures it); colour and depth are paired by capture time "
        "(default: the camera file's depth_latency_s, else 0)"
    )


class McapSource(Source[McapConfig]):
    """MCAP replay: slamkit recordings (foxglove schemas) and ROS 2 sensor_msgs Image/CompressedImage/CameraInfo."""

    name = "mcap"

    @classmethod
    def probe(cls, path: Path) -> bool:
        return path.is_file() and path.suffix.lower() == ".mcap"

    def __init__(self, config: McapConfig | None = None) -> None:
        super().__init__(config)
        c = self.config
        if c.path is None:
            raise SourceError("mcap source: no file given (pass RECORDING or --set source.path=FILE.mcap)")
        self.path = Path(c.path)
        if not self.path.is_file():
            raise SourceError(f"MCAP file {self.path} does not exist")
        with open(self.path, "rb") as fh:
            if fh.read(8)[:5] != b"\x89MCAP":
                raise SourceError(f"{self.path} is not an MCAP file (bad magic); re-record it")
        self._gt: list[StampedPose] = []
        self.metadata = self._read_metadata()
        self.depth_scale = float(self.metadata.get("depth_scale", 1000.0))
        self.depth_readout_s = float(self.metadata.get("depth_readout_s", 0.0))  # the recorded camera's shutter
        try:  # and its depth calibration
            gx, gy = (float(v) for v in self.metadata.get("disparity_gradient", "0 0").split())
        except ValueError:
            raise SourceError(f"{self.path}: metadata disparity_gradient {self.metadata['disparity_gradient']!r} is "
                              "not two numbers; re-record it") from None
        self.disparity_gradient = (gx, gy)
        self.topics = self._choose_topics()

    def _reader(self, fh: Any, streaming: bool = True) -> Any:
        """Streaming (record by record, so everything before a damaged spot is read) or seeking (summary)."""
        from mcap.reader import NonSeekingReader, SeekingReader
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        cls = NonSeekingReader if streaming else SeekingReader
        return cls(fh, validate_crcs=True, decoder_factories=[ProtobufDecoders(), Ros2Decoders()])

    def _read_metadata(self) -> dict[str, str]:
        """slamkit's metadata record: written before the first message, so found even in a cut file."""
        from mcap.records import Message, Metadata
        from mcap.stream_reader import StreamReader

        try:
            with open(self.path, "rb") as fh:
                for record in StreamReader(fh, skip_magic=False).records:
                    if isinstance(record, Metadata) and record.name == "slamkit":
                        return dict(record.metadata)
                    if isinstance(record, Message):
                        break
        except Exception:
            pass
        return {}

    def _choose_topics(self) -> dict[str, str | None]:
        """Topics from config, else slamkit's defaults, else the first matching ROS 2 topics."""
        c = self.config
        channels: dict[str, str] = {}
        try:
            with open(self.path, "rb") as fh:
                summary = self._reader(fh, streaming=False).get_summary()
                if summary is not None:
                    for ch in summary.channels.values():
                        channels[ch.topic] = summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else ""
        except Exception:
            summary = None  # a file without a summary (cut off while recording): fall back to the defaults
        if summary is None:
            channels = {}

        def pick(explicit: str | None, default: str, want: tuple[str, ...], hint: str) -> str | None:
            if explicit:
                if channels and explicit not in channels:
                    raise SourceError(f"{self.path}: no topic {explicit!r} (topics: {', '.join(sorted(channels))})")
                return explicit
            if not channels or default in channels:
                return default
            for topic, schema in sorted(channels.items()):
                if schema.endswith(want) and hint in topic:
                    return topic
            for topic, schema in sorted(channels.items()):
                if schema.endswith(want):
                    return topic
            return None

        img = ("Image", "CompressedImage", "RawImage")
        color = pick(c.color_topic, COLOR_TOPIC, img, "color") or pick(None, COLOR_TOPIC, img, "rgb")
        depth = pick(c.depth_topic, DEPTH_TOPIC, img, "depth")
        calib = pick(c.calibration_topic, CALIBRATION_TOPIC, ("CameraCalibration", "CameraInfo"), "color")
        if color is None or depth is None or color == depth:
            raise SourceError(
                f"{self.path}: cannot tell the colour and depth topics apart (topics: {', '.join(sorted(channels))}); "
                "set source.color_topic and source.depth_topic"
            )
        return {"color": color, "depth": depth, "calibration": calib, "gt": c.ground_truth_topic}

    def frames(self) -> Iterator[RGBDFrame]:
        c = self.config
        cam = resolve_camera(c.camera) if c.camera is not None else None
        # a camera file with depth_camera + T_color_depth: depth comes from its own camera (7-Scenes style)
        reg = resolve_depth_registration(c.camera, cam) if c.camera is not None and cam is not None else None
        latency = c.depth_latency_s if c.depth_latency_s is not None else (
            resolve_depth_latency(c.camera) if c.camera is not None else 0.0)
        colors: deque[tuple[float, Any]] = deque()
        depths: deque[tuple[float, Any]] = deque()
        index = 0
        topics = [t for t in self.topics.values() if t]
        last_depth_t = -np.inf

        def emit(final: bool) -> Iterator[RGBDFrame]:
            nonlocal index
            while colors and (final or colors[0][0] + c.max_dt < last_depth_t):
                t_c, msg_c = colors.popleft()
                while depths and depths[0][0] < t_c - c.max_dt:
                    depths.popleft()
                if not depths:
                    continue
                k = int(np.argmin([abs(t - t_c) for t, _ in depths]))
                if abs(depths[k][0] - t_c) > c.max_dt:
                    continue
                t_d, msg_d = depths[k]
                del depths[k]
                if cam is None:
                    raise SourceError(f"{self.path}: no calibration before frame {index} (topic "
                                      f"{self.topics['calibration']}); set source.camera")
                try:
                    color = decode_color(msg_c)
                    depth = decode_depth_m(msg_d, self.depth_scale)
                except ValueError as exc:
                    raise SourceError(f"{self.path}: frame {index} at t={t_c:.6f}: {exc}") from None
                if reg is not None:
                    depth = reg.apply(depth)
                if color.shape[:2] != depth.shape:
                    raise SourceError(f"{self.path}: frame {index}: colour {color.shape[1]}x{color.shape[0]} and depth "
                                      f"{depth.shape[1]}x{depth.shape[0]} differ in size")
                yield RGBDFrame(index, t_c, color, depth, cam, {"mcap": str(self.path)}, t_c, t_d + latency)
                index += 1

        try:
            with open(self.path, "rb") as fh:
                for _schema, channel, message, decoded in self._reader(fh).iter_decoded_messages(topics=topics, log_time_order=False):
                    topic = channel.topic
                    t = _stamp_s(decoded, message.log_time)
                    if topic == self.topics["color"]:
                        colors.append((t, decoded))
                    elif topic == self.topics["depth"]:
                        t -= latency  # its capture time
                        depths.append((t, decoded))
                        last_depth_t = max(last_depth_t, t)
                    elif topic == self.topics["calibration"] and cam is None:
                        cam = camera_from_calibration(decoded, self.depth_scale, self.depth_readout_s, self.disparity_gradient,
                                                      f"{self.path}: {topic}")
                    elif topic == self.topics["gt"]:
                        self._gt.append(_transform_pose(decoded))
                        continue
                    yield from emit(False)
        except SourceError:
            raise
        except Exception as exc:  # truncated chunk, bad CRC, unknown schema...
            where = f" after frame {index - 1}" if index else " before the first frame"
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise SourceError(f"{self.path}: damaged or unreadable{where} ({type(exc).__name__}: {first})") from None
        yield from emit(True)

    def ground_truth(self) -> list[StampedPose] | None:
        if not self._gt:  # also readable before or without iterating the frames
            try:
                with open(self.path, "rb") as fh:
                    for _s, _c, _m, decoded in self._reader(fh).iter_decoded_messages(topics=[self.topics["gt"]], log_time_order=False):
                        self._gt.append(_transform_pose(decoded))
            except Exception:
                pass
        return sorted(self._gt, key=lambda p: p.timestamp) or None


def _transform_pose(msg: Any) -> StampedPose:
    q = np.array([msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w])
    t = np.array([msg.translation.x, msg.translation.y, msg.translation.z])
    return StampedPose(msg.timestamp.seconds + msg.timestamp.nanos * 1e-9, se3(Rotation.from_quat(q).as_matrix(), t))


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(McapSource)
