"""Orbbec cameras (Astra, Femto, Gemini) through Orbbec SDK v2's Python bindings (``pyorbbecsdk2``, imported as
``pyorbbecsdk``): live devices and the SDK's own ``.bag`` recordings.

Install the bindings with ``pip install --no-deps pyorbbecsdk2``: the wheel declares opencv-python, open3d and
pygame as requirements, which would install a second OpenCV and a second Open3D over slamkit's; the module needs none
of them. The streams' intrinsics, distortion, depth scale and depth-to-colour extrinsics are read from the frames'
stream profiles, never assumed. Depth is registered to colour by slamkit (``DepthToColor``) or by the SDK's
``AlignFilter`` (``align: sdk``). Many Orbbec devices also speak OpenNI2 (docs/guide/sensors.md says which path to
take).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import KINECT_DEPTH_NOISE, CameraModel, PluginRegistry, RGBDFrame, Source, SourceError, hookimpl
from slamkit.plugin.sources import CameraChoice, DepthToColor, choose_camera

from .rgbd_device import DeviceConfig, first_line, float32_decimal, registration, stereo_noise

INSTALL_HINT = ("install Orbbec SDK v2's Python bindings without their declared extras: pip install --no-deps "
                "pyorbbecsdk2 (docs/guide/sensors.md says why)")

#: how each colour format the SDK streams becomes BGR (MJPG is decoded)
_COLOR: dict[str, int | None] = {"RGB": cv2.COLOR_RGB2BGR, "BGR": None, "YUYV": cv2.COLOR_YUV2BGR_YUYV,
                                 "YUY2": cv2.COLOR_YUV2BGR_YUY2, "UYVY": cv2.COLOR_YUV2BGR_UYVY, "MJPG": None}


def _ob() -> Any:
    try:
        import pyorbbecsdk as ob
    except ImportError:
        raise SourceError(f"orbbec source: the SDK is missing; {INSTALL_HINT}") from None
    # the SDK logs to ./Log/OrbbecSDK.log.txt and the console by default: nothing of it belongs in the user's folder
    ob.Context.set_logger_to_file(ob.OBLogLevel.NONE, "")
    ob.Context.set_logger_to_console(ob.OBLogLevel.NONE)
    return ob


def depth_noise(model: str, baseline_mm: float, depth_fx: float) -> tuple[tuple[float, float, float], str]:
    """The depth noise of an Orbbec ``model``: a Gemini's active stereo from the baseline the device reports, else
    (the structured-light Astra, the time-of-flight Femto) a Kinect v1's, said as such."""
    if "Gemini" in model and baseline_mm > 0:
        return stereo_noise(depth_fx, baseline_mm / 1000.0), f"stereo, the device's {baseline_mm:g} mm baseline"
    return KINECT_DEPTH_NOISE, f"a Kinect v1's (no model of {model or 'this device'}'s depth noise)"


def _distortion(profile: Any, what: str) -> tuple[float, ...]:
    d = profile.get_distortion()
    k6 = tuple(float(getattr(d, k)) for k in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"))
    if not any(k6):
        return ()
    model = str(d.model).rsplit(".", 1)[-1]
    if model == "BROWN_CONRADY":
        return k6[:5]
    if model == "BROWN_CONRADY_K6":  # the rational model: OpenCV's with k4..k6
        return k6
    raise SourceError(f"orbbec source: the {what} stream's distortion model {model} is not OpenCV's; calibrate the "
                      "camera (slamkit calibrate) and set source.camera to the camera file")


def _camera(profile: Any, depth_scale: float, noise: tuple[float, float, float], what: str) -> CameraModel:
    i = profile.get_intrinsic()
    return CameraModel(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.cx), float(i.cy),
                       _distortion(profile, what), depth_scale, 0.0, (0.0, 0.0), noise)


def transform_from_extrinsic(extrinsic: Any) -> NDArray[np.float64]:
    """The 4x4 transform (metres) of an Orbbec extrinsic (a row-major rotation, a translation in millimetres)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(extrinsic.rot, np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(extrinsic.transform, np.float64).reshape(3) / 1000.0
    return T


class OrbbecConfig(DeviceConfig):
    path: Path | None = Field(None, description="a .bag recording made by the Orbbec SDK or OrbbecViewer; none: a "
                              "live camera")
    timeout_s: float = Field(5.0, gt=0, description="live: no frame for this long ends the run with an error")


class FrameConverter:
    """SDK frame sets (a device's, a recording's, or made in software) to RGB-D frames: the camera from the first
    one's stream profiles, depth registered to colour by slamkit or by the SDK's AlignFilter."""

    def __init__(self, config: OrbbecConfig, model: str = "", baseline_mm: float = 0.0) -> None:
        self.ob = _ob()
        self.config, self.model, self.baseline_mm = config, model, baseline_mm
        self.camera_choice: CameraChoice | None = None
        self._reg: DepthToColor | None = None
        self._align: Any = None

    def convert(self, frames: Any, index: int) -> RGBDFrame | None:
        """The RGB-D frame of one SDK frame set; None where it lacks colour or depth. The first one also sets the
        camera from its streams' profiles."""
        if self.config.align == "sdk":
            if self._align is None:
                self._align = self.ob.AlignFilter(align_to_stream=self.ob.OBStreamType.COLOR_STREAM)
            aligned = self._align.process(frames)
            frames = aligned.as_frame_set() if aligned is not None else None
        if frames is None:
            return None
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if color is None or depth is None:
            return None
        if self.camera_choice is None:
            self._note_camera(color, depth)
        assert self.camera_choice is not None
        cam = self.camera_choice.camera
        raw = np.frombuffer(depth.get_data(), np.uint16)
        w, h = int(depth.get_width()), int(depth.get_height())
        if raw.size != w * h:
            raise SourceError(f"orbbec source: frame {index}: depth data of {raw.size} values for a {w}x{h} image")
        depth_m = raw.reshape(h, w).astype(np.float32) * np.float32(1.0 / cam.depth_scale)
        if self._reg is not None:
            depth_m = self._reg.apply(depth_m)
        bgr = _bgr(color, index, (cam.width, cam.height))
        stamp_c, stamp_d = color.get_timestamp_us() * 1e-6, depth.get_timestamp_us() * 1e-6
        return RGBDFrame(index, stamp_d, bgr, depth_m, cam, {"orbbec_frame": int(color.get_index())}, stamp_c, stamp_d)

    def _note_camera(self, color: Any, depth: Any) -> None:
        cp = color.get_stream_profile().as_video_stream_profile()
        dp = depth.get_stream_profile().as_video_stream_profile()
        mm_per_unit = float(depth.as_depth_frame().get_depth_scale())
        if not 0 < mm_per_unit < 1000:
            raise SourceError(f"orbbec source: the depth scale {mm_per_unit} mm per unit is not a camera's")
        scale = 1000.0 / float32_decimal(mm_per_unit)  # raw units per metre
        depth_fx = float(dp.get_intrinsic().fx)
        noise, noise_origin = depth_noise(self.model, self.baseline_mm, depth_fx)
        color_cam = _camera(cp, scale, noise, "colour")
        where = f"the {self.model or 'Orbbec'} {'recording ' + str(self.config.path) if self.config.path else 'stream'}"
        origin = f"{where}'s colour intrinsics"
        if self.config.camera is not None:
            given = choose_camera(self.config.camera)
            color_cam = replace(given.camera, depth_scale=scale, depth_noise=noise)
            origin = f"{given.origin}; depth scale and noise from {where}"
        depth_cam = _camera(dp, scale, noise, "depth")
        T = transform_from_extrinsic(dp.get_extrinsic_to(cp))
        self._reg, how = registration(depth_cam, color_cam, T, self.config.align == "sdk")
        self.camera_choice = CameraChoice(color_cam, f"{origin}, depth scale {mm_per_unit:g} mm per unit, {how}; depth "
                                                     f"noise: {noise_origin}")


class OrbbecSource(Source[OrbbecConfig]):
    """Orbbec camera (live, depth registered to colour) or a .bag recording of one made by its SDK."""

    name = "orbbec"

    def __init__(self, config: OrbbecConfig | None = None) -> None:
        super().__init__(config)
        self.ob = _ob()
        c = self.config
        self.live = c.path is None
        self._device: Any = self._open_recording(Path(c.path)) if c.path is not None else self._find_device()
        self.model = str(self._device.get_device_info().get_name())
        try:
            baseline_mm = float(self._device.get_baseline().baseline)
        except RuntimeError:  # a device without a stereo baseline (structured light, ToF), or a recording without one
            baseline_mm = 0.0
        self.converter = FrameConverter(c, self.model, baseline_mm)

    def _open_recording(self, path: Path) -> Any:
        if not path.is_file():
            raise SourceError(f"Orbbec recording {path} does not exist")
        try:
            return self.ob.PlaybackDevice(str(path))
        except RuntimeError as exc:
            raise SourceError(f"{path}: not an Orbbec recording the SDK can open ({first_line(exc)}); record it "
                              "with OrbbecViewer or the SDK's recorder") from None

    def _find_device(self) -> Any:
        serials = self._serials()
        if not serials:
            raise SourceError("orbbec source: no Orbbec camera is connected; plug one in (USB 3), check its udev rules "
                              "(the SDK ships install_udev_rules.sh), or replay a recording (source.path=FILE.bag)")
        serial = self.config.serial
        if serial is not None and serial not in serials:
            raise SourceError(f"orbbec source: no camera with serial {serial}; connected: {', '.join(serials)}")
        if serial is None and len(serials) > 1:
            raise SourceError(f"orbbec source: {len(serials)} cameras are connected ({', '.join(serials)}); choose one "
                              "with --set source.serial=SERIAL")
        return self.ob.Context().query_devices().get_device_by_serial_number(serial or serials[0])

    def _serials(self) -> list[str]:
        """The connected cameras' serial numbers; the SDK's context is gone on return (one kept alive while a
        recording is opened makes the SDK wait a minute). SDK objects that only a reference cycle still holds (an
        earlier source's frames) make a new context wait a minute too: they are collected first."""
        gc.collect()
        devices = self.ob.Context().query_devices()
        return [str(devices.get_device_serial_number_by_index(k)) for k in range(devices.get_count())]

    def frames(self) -> Iterator[RGBDFrame]:
        ob, c = self.ob, self.config
        pipeline = ob.Pipeline(self._device)
        config = ob.Config()
        try:
            for sensor, fmt in ((ob.OBSensorType.DEPTH_SENSOR, ob.OBFormat.Y16), (ob.OBSensorType.COLOR_SENSOR, ob.OBFormat.RGB)):
                profiles = pipeline.get_stream_profile_list(sensor)
                profile = (profiles.get_video_stream_profile(c.width, c.height, fmt, c.fps) if self.live
                           else profiles.get_default_video_stream_profile())
                config.enable_stream(profile)
            config.set_frame_aggregate_output_mode(ob.OBFrameAggregateOutputMode.FULL_FRAME_REQUIRE)
            if self.live:
                pipeline.enable_frame_sync()
            pipeline.start(config)
        except RuntimeError as exc:
            what = f"{c.width}x{c.height} at {c.fps} fps" if self.live else f"the recording {c.path}"
            raise SourceError(f"orbbec source: the {self.model or 'camera'} cannot stream {what} ({first_line(exc)}); "
                              "choose a mode OrbbecViewer lists") from None
        index, waited = 0, 0.0
        try:
            while True:
                frames = pipeline.wait_for_frames(100)
                if frames is None:
                    waited += 0.1
                    if not self.live and self._device.get_playback_status() == ob.OBPlaybackStatus.STOPPED:
                        return
                    if self.live and waited >= c.timeout_s:
                        raise SourceError(f"orbbec source: no frames from the {self.model} for {c.timeout_s:g} s; check "
                                          "its cable (USB 3) and that no other program streams it")
                    continue
                waited = 0.0
                frame = self.converter.convert(frames, index)
                self.camera_choice = self.converter.camera_choice
                if frame is not None:
                    yield frame
                    index += 1
        finally:
            try:
                pipeline.stop()
            except RuntimeError:
                pass


def _bgr(color: Any, index: int, size: tuple[int, int]) -> NDArray[np.uint8]:
    """The colour frame as BGR, of the camera's ``size`` (w, h)."""
    fmt = str(color.get_format()).rsplit(".", 1)[-1]
    if fmt not in _COLOR:
        raise SourceError(f"orbbec source: colour format {fmt} is not read (take one of {', '.join(_COLOR)})")
    data = np.frombuffer(color.get_data(), np.uint8)
    w, h = size
    if fmt == "MJPG":
        img = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if img is None or img.shape[:2] != (h, w):
            raise SourceError(f"orbbec source: frame {index}: its MJPG colour image does not decode to {w}x{h}")
        return np.asarray(img, np.uint8)
    channels = 3 if fmt in ("RGB", "BGR") else 2
    if data.size != w * h * channels:
        raise SourceError(f"orbbec source: frame {index}: colour data of {data.size} bytes for a {w}x{h} {fmt} image")
    img = data.reshape(h, w, channels)
    conversion = _COLOR[fmt]
    return np.ascontiguousarray(img) if conversion is None else np.asarray(cv2.cvtColor(img, conversion), np.uint8)


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(OrbbecSource)
