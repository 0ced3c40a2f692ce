"""MCAP recordings: slamkit's own (foxglove protobuf schemas) and ROS 2 bags (sensor_msgs, CDR)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field
from scipy.spatial.transform import Rotation

from slamkit.plugin import (
    KINECT_DEPTH_NOISE,
    CameraModel,
    PluginRegistry,
    RGBDFrame,
    Source,
    SourceError,
    SourceSettings,
    StampedPose,
    UnreadableFrame,
    hookimpl,
    se3,
)
from slamkit.plugin.sources import (
    CALIBRATION_TOPIC,
    COLOR_TOPIC,
    DEPTH_TOPIC,
    GT_TOPIC,
    CameraChoice,
    CameraSpec,
    DepthToColor,
    ImageSizeError,
    associate,
    camera_from_calibration,
    choose_camera,
    given_depth_latency,
    resolve_depth_registration,
)

from .mcap_decode import Damaged, choose_topics, decode_color, decode_depth_m, read_channels, read_messages, read_metadata


class McapConfig(SourceSettings):
    path: Path | None = Field(None, description="the .mcap file (set from RECORDING)")
    color_topic: str | None = Field(None, description=f"default: {COLOR_TOPIC} or the first colour image topic")
    depth_topic: str | None = Field(None, description=f"default: {DEPTH_TOPIC} or the first depth image topic")
    calibration_topic: str | None = Field(None, description=f"default: {CALIBRATION_TOPIC} or a CameraInfo topic")
    ground_truth_topic: str = Field(GT_TOPIC, description="FrameTransform poses of the camera (camera-to-world)")
    camera: CameraSpec | None = Field(None, description="a camera instead of the recorded calibration (a preset, a file)")
    depth_model: CameraSpec | None = Field(
        None, description="a preset or camera file whose depth model (rolling-shutter readout, disparity gradient, depth "
        "latency) goes with the recorded calibration: a ROS 2 bag records none (freiburg1 for a TUM sequence)"
    )
    max_dt: float = Field(0.02, gt=0, description="max colour/depth timestamp difference (s)")
    timestamp: Literal["depth", "rgb"] = Field(
        "depth", description="stamp each frame with its depth image's capture time or its colour image's stamp, as the "
        "tum source does (a recording of a TUM folder replays as the folder)"
    )
    depth_latency_s: float | None = Field(
        None, ge=-0.1, le=0.1, description="depth images were taken this long before their stamps, on the colour "
        "stamps' clock (`slamkit calibrate latency` measures it); colour and depth are paired by capture time "
        "(default: the camera file's depth_latency_s, else the recording's own, else what pipeline.depth_latency says)"
    )


class _Pairing:
    """Colour and depth images paired as the tum source pairs a folder's lists: by nearest capture time within
    ``max_dt``, the closest pairs first over the whole recording (``associate``), from a first pass over the
    stamps; the second pass hands out each pair as soon as both its images have come."""

    def __init__(self, colour_stamps: list[float], depth_captures: list[float], max_dt: float) -> None:
        tc, td = np.asarray(colour_stamps), np.asarray(depth_captures)
        oc, od = np.argsort(tc, kind="stable"), np.argsort(td, kind="stable")
        i, j = associate(tc[oc], td[od], max_dt)
        self.pairs = sorted(zip(oc[i].tolist(), od[j].tolist()))  # (colour, depth) arrival numbers, colour order
        self.wanted_c = {c for c, _ in self.pairs}
        self.wanted_d = {d for _, d in self.pairs}
        self.colors: dict[int, tuple[float, Any]] = {}
        self.depths: dict[int, tuple[float, Any]] = {}
        self.n_colors = self.n_depths = 0
        self._next = 0

    def add_color(self, t: float, msg: Any) -> None:
        if self.n_colors in self.wanted_c:
            self.colors[self.n_colors] = (t, msg)
        self.n_colors += 1

    def add_depth(self, t: float, msg: Any) -> None:
        if self.n_depths in self.wanted_d:
            self.depths[self.n_depths] = (t, msg)
        self.n_depths += 1

    def ready(self) -> Iterator[tuple[float, Any, float, Any]]:
        """(colour stamp, colour message, depth capture time, depth message) of the next pairs whose images came."""
        while self._next < len(self.pairs):
            c, d = self.pairs[self._next]
            if c not in self.colors or d not in self.depths:
                return
            (t_c, msg_c), (t_d, msg_d) = self.colors.pop(c), self.depths.pop(d)
            self._next += 1
            yield t_c, msg_c, t_d, msg_d

    def wanted(self, start: int, stride: int) -> bool:
        """Whether the pair just handed out is one of the frames from ``start`` every ``stride``-th."""
        n = self._next - 1
        return n >= start and (n - start) % stride == 0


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
        self._bad_gt = 0
        self._read_one = False
        self.metadata = read_metadata(self.path)
        try:
            self.depth_scale = float(self.metadata.get("depth_scale", 1000.0))
            self.depth_readout_s = float(self.metadata.get("depth_readout_s", 0.0))  # the recorded camera's shutter
            recorded_latency = float(self.metadata["depth_latency_s"]) if "depth_latency_s" in self.metadata else None
            gx, gy = (float(v) for v in self.metadata.get("disparity_gradient", "0 0").split())  # and depth calibration
            noise = tuple(float(v) for v in self.metadata.get("depth_noise", "").split()) or KINECT_DEPTH_NOISE
            a, b, z0 = noise
        except ValueError:
            raise SourceError(f"{self.path}: its slamkit metadata is damaged ({self.metadata}); re-record it") from None
        self.disparity_gradient = (gx, gy)
        self.depth_noise = (a, b, z0)
        self.topics = {**choose_topics(self.path, read_channels(self.path), c.color_topic, c.depth_topic,
                                       c.calibration_topic), "gt": c.ground_truth_topic}
        self._model = choose_camera(c.depth_model) if c.depth_model is not None else None
        self._reg: DepthToColor | None = None
        spec = c.camera if c.camera is not None else c.depth_model
        given = c.depth_latency_s if c.depth_latency_s is not None else (
            given_depth_latency(spec) if spec is not None else None)
        if given is None:
            given = recorded_latency  # (where the recorded source knew it)
        self._latency: float = given or 0.0
        self.depth_latency_s, self.depth_latency_given = self._latency, given is not None
        if c.camera is not None:
            self.camera_choice = choose_camera(c.camera)
            # a camera file with depth_camera + T_color_depth: depth comes from its own camera (7-Scenes style)
            self._reg = resolve_depth_registration(c.camera, self.camera_choice.camera)

    def _calibration(self, msg: Any, topic: str) -> None:
        """The recorded calibration becomes the camera, with the recording's depth model or ``depth_model``'s."""
        readout, gradient, noise = self.depth_readout_s, self.disparity_gradient, self.depth_noise
        if self._model is not None:
            m = self._model.camera
            readout, gradient, noise = m.depth_readout_s, m.disparity_gradient, m.depth_noise
            model = f"the depth model of {self._model.origin}"
        elif self.metadata:
            model = "the depth model in its slamkit metadata"
        else:
            model = "no depth model recorded (source.depth_model=PRESET or a camera file adds one)"
        cam = camera_from_calibration(msg, self.depth_scale, readout, gradient, f"{self.path}: {topic}", noise)
        self.camera_choice = CameraChoice(cam, f"the recording's calibration on {topic}, {model}")

    def frames(self) -> Iterator[RGBDFrame | UnreadableFrame]:
        c, topics = self.config, self.topics
        pairing, end, lost = self._pairing(), None, list[str]()
        index = 0
        try:
            for topic, t, decoded in read_messages(self.path, [t for t in topics.values() if t], lost):
                if topic == topics["color"]:
                    pairing.add_color(t, decoded)
                elif topic == topics["depth"]:
                    pairing.add_depth(t - self._latency, decoded)  # its capture time
                elif decoded is None:
                    continue
                elif topic == topics["calibration"] and self.camera_choice is None:
                    self._calibration(decoded, topic)
                elif topic == topics["gt"]:
                    self._add_ground_truth(decoded)
                if self.camera_choice is None:
                    continue  # a frame's calibration may come after its images
                for pair in pairing.ready():
                    if pairing.wanted(c.start, c.stride):
                        yield self._frame(index, *pair)
                        index += 1
                if lost and c.on_error == "stop":
                    raise SourceError(f"{self.path}: {lost[0]}")
        except Damaged as exc:
            end = f"{self.path}: damaged or cut short after frame {index - 1} ({exc})" if index else \
                f"{self.path}: damaged or cut short before the first frame ({exc})"
        for pair in pairing.ready():  # pairs still waiting for a calibration
            if pairing.wanted(c.start, c.stride):
                yield self._frame(index, *pair)
                index += 1
        if not index and end is None and not lost and c.start:
            raise SourceError(f"{self.path}: source.start={c.start} is past the end (it has {len(pairing.pairs)} frames)")
        if not index and (end is not None or lost):
            raise SourceError(end or f"{self.path}: {lost[0]}; no frame could be read")
        if end is not None and c.on_error == "stop":
            raise SourceError(end)
        self.warnings.extend(f"{self.path}: {what}" for what in lost)
        if end is not None:
            self.warnings.append(f"{end}; the frames before it were read")

    def _pairing(self) -> _Pairing:
        """The first pass: every colour and depth stamp (up to any damage), paired."""
        stamps: dict[str, list[float]] = {self.topics["color"] or "": [], self.topics["depth"] or "": []}
        try:
            for topic, t, _ in read_messages(self.path, list(stamps), []):
                stamps[topic].append(t)
        except Damaged:  # the second pass says where the damage is
            pass
        colour, depth = (stamps[self.topics[k] or ""] for k in ("color", "depth"))
        return _Pairing(colour, [t - self._latency for t in depth], self.config.max_dt)

    def _frame(self, index: int, t_c: float, msg_c: Any, t_d: float, msg_d: Any) -> RGBDFrame | UnreadableFrame:
        if self.camera_choice is None:
            raise SourceError(f"{self.path}: no calibration before frame {index} (topic {self.topics['calibration']}); "
                              "set source.camera")
        cam: CameraModel = self.camera_choice.camera
        stamp = t_d if self.config.timestamp == "depth" else t_c
        depth_cam = self._reg.depth_camera if self._reg is not None else cam
        if msg_c is None or msg_d is None:
            which = "colour" if msg_c is None else "depth"
            return self.config.unreadable(index, stamp, f"{self.path}: frame {index} at t={t_c:.6f}: its {which} "
                                                        "message is damaged")
        try:
            color = decode_color(msg_c, (cam.width, cam.height))
            depth = decode_depth_m(msg_d, self.depth_scale, (depth_cam.width, depth_cam.height))
            if self._reg is not None:
                depth = self._reg.apply(depth)
            if color.shape[:2] != (cam.height, cam.width) or depth.shape != (cam.height, cam.width):
                raise ImageSizeError(f"colour {color.shape[1]}x{color.shape[0]} and depth {depth.shape[1]}x"
                                     f"{depth.shape[0]}, the camera {cam.width}x{cam.height}")
        except ImageSizeError as exc:
            misfit = f"{self.path}: frame {index}: the images do not fit the camera ({exc}; {self.camera_choice.origin})"
            if not self._read_one:  # nothing of the recording fits the camera: the camera is wrong, not a frame
                raise SourceError(f"{misfit}; set source.camera") from None
            return self.config.unreadable(index, stamp, misfit)
        except ValueError as exc:
            return self.config.unreadable(index, stamp, f"{self.path}: frame {index} at t={t_c:.6f}: {exc}")
        self._read_one = True
        return RGBDFrame(index, stamp, color, depth, cam, {"mcap": str(self.path)}, t_c, t_d + self._latency)

    def ground_truth(self) -> list[StampedPose] | None:
        if not self._gt:  # also readable before or without iterating the frames
            try:
                for _t, _s, decoded in read_messages(self.path, [self.topics["gt"] or ""], []):
                    if decoded is not None:
                        self._add_ground_truth(decoded)
            except Damaged:  # the poses before the damage
                pass
        return sorted(self._gt, key=lambda p: p.timestamp) or None

    def _add_ground_truth(self, msg: Any) -> None:
        pose = _transform_pose(msg)
        if pose is not None:
            self._gt.append(pose)
            return
        self._bad_gt += 1
        if self._bad_gt == 1:
            self.warnings.append(f"{self.path}: ground truth on {self.topics['gt']}: a pose with a zero or non-finite "
                                 "rotation or position was left out (and any like it)")


def _transform_pose(msg: Any) -> StampedPose | None:
    """A ground-truth pose, or None where it cannot be one (a zero or non-finite quaternion, a non-finite position)."""
    q = np.array([msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w], np.float64)
    t = np.array([msg.translation.x, msg.translation.y, msg.translation.z], np.float64)
    stamp = msg.timestamp.seconds + msg.timestamp.nanos * 1e-9
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t)) and np.isfinite(stamp) and np.linalg.norm(q) > 1e-6):
        return None
    return StampedPose(stamp, se3(Rotation.from_quat(q).as_matrix(), t))


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(McapSource)
