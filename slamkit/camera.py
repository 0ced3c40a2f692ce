"""Camera files and the known calibrations of common RGB-D datasets.

A camera file is YAML with ``width, height, fx, fy, cx, cy`` and optional ``distortion`` (k1 k2 p1 p2 k3),
``depth_scale`` (raw units per metre) and ``depth_readout_s`` (the depth image's rolling-shutter readout, first
row to last; 0 or absent: all rows at once). Every source accepts one through its ``camera`` option.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from .errors import ConfigError
from .registry import unknown_message
from .types import CameraModel

__all__ = [
    "KINECT_DEPTH_READOUT_S",
    "KNOWN_CAMERAS",
    "DepthToColor",
    "camera_file_of",
    "camera_from_dict",
    "camera_to_dict",
    "load_camera_file",
    "resolve_camera",
    "resolve_depth_latency",
    "resolve_depth_registration",
]

#: The depth readout of a Kinect v1-class sensor (PrimeSense: Kinect, Xtion): a rolling shutter read over its
#: whole 30 Hz frame period. Not measured per device; 20 ms gave the same accuracy on the TUM excerpts.
KINECT_DEPTH_READOUT_S = 1.0 / 30.0

#: TUM RGB-D benchmark calibrations (640x480, depth PNG value / 5000 = metres; all taken with Kinect v1-class
#: sensors) and the ROS default (which assumes nothing about the shutter).
KNOWN_CAMERAS: dict[str, CameraModel] = {
    # freiburg1's disparity gradient is slamkit's own measurement (`slamkit calibrate disparity`, no ground truth):
    # the mean of its estimates on the fr1_rpy and fr1_xyz excerpts, gx 0.0260 and 0.0338, gy 0 (undetermined)
    # and -0.0033; the benchmark gives the other two cameras none
    "freiburg1": CameraModel(640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633), 5000.0,
                             KINECT_DEPTH_READOUT_S, (0.0299, -0.0017)),
    "freiburg2": CameraModel(640, 480, 520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172), 5000.0,
                             KINECT_DEPTH_READOUT_S),
    "freiburg3": CameraModel(640, 480, 535.4, 539.2, 320.1, 247.6, (), 5000.0, KINECT_DEPTH_READOUT_S),
    "ros_default": CameraModel(640, 480, 525.0, 525.0, 319.5, 239.5, (), 5000.0),
}

_FIELDS = ("width", "height", "fx", "fy", "cx", "cy")


def camera_from_dict(data: dict[str, Any], where: str) -> CameraModel:
    missing = [k for k in _FIELDS if k not in data]
    if missing:
        raise ConfigError(f"{where}: camera is missing {', '.join(missing)}")
    unknown = set(data) - {*_FIELDS, "distortion", "depth_scale", "depth_correction", "depth_camera", "T_color_depth",
                           "depth_latency_s", "depth_readout_s", "disparity_gradient"}
    if unknown:
        raise ConfigError(f"{where}: unknown camera key(s) {', '.join(sorted(unknown))}")
    try:
        cam = CameraModel(
            width=int(data["width"]),
            height=int(data["height"]),
            fx=float(data["fx"]),
            fy=float(data["fy"]),
            cx=float(data["cx"]),
            cy=float(data["cy"]),
            distortion=tuple(float(d) for d in (data.get("distortion") or ())),
            depth_scale=float(data.get("depth_scale", 5000.0)),
            depth_readout_s=float(data.get("depth_readout_s") or 0.0),
            disparity_gradient=_gradient(data.get("disparity_gradient"), where),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: camera values must be numbers ({exc})") from None
    if cam.width <= 0 or cam.height <= 0 or cam.fx <= 0 or cam.fy <= 0 or cam.depth_scale <= 0:
        raise ConfigError(f"{where}: camera size, focal lengths and depth_scale must be positive")
    if not 0.0 <= cam.depth_readout_s <= 0.1:
        raise ConfigError(f"{where}: depth_readout_s must be between 0 and 0.1 s, got {cam.depth_readout_s}")
    return cam


def _gradient(value: Any, where: str) -> tuple[float, float]:
    if value is None:
        return (0.0, 0.0)
    try:
        gx, gy = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: disparity_gradient must be two numbers [gx, gy] (1/m), got {value!r}") from None
    if not (abs(gx) < 0.5 and abs(gy) < 0.5):
        raise ConfigError(f"{where}: disparity_gradient {value!r} is beyond +-0.5 1/m: not a calibration of a depth sensor")
    return (gx, gy)


def camera_to_dict(cam: CameraModel) -> dict[str, Any]:
    """The camera-file mapping of a camera (``depth_readout_s`` only for a rolling shutter,
    ``disparity_gradient`` only where calibrated)."""
    data = {
        "width": cam.width,
        "height": cam.height,
        "fx": cam.fx,
        "fy": cam.fy,
        "cx": cam.cx,
        "cy": cam.cy,
        "distortion": list(cam.distortion),
        "depth_scale": cam.depth_scale,
    }
    if cam.depth_readout_s:
        data["depth_readout_s"] = cam.depth_readout_s
    if any(cam.disparity_gradient):
        data["disparity_gradient"] = list(cam.disparity_gradient)
    return data


def load_camera_file(path: Path) -> CameraModel:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"camera file {path} does not exist") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"camera file {path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"camera file {path}: expected a mapping of camera values")
    return camera_from_dict(data, f"camera file {path}")


def resolve_camera(spec: str | dict[str, Any], folder: Path | None = None) -> CameraModel:
    """A camera from a known name, a camera-file path, an inline mapping, or ``auto``.

    ``auto`` takes ``camera.yaml`` inside ``folder`` if present, else a TUM calibration whose name (or
    ``fr1``/``fr2``/``fr3``) appears in the folder name, else the ROS default.
    """
    if isinstance(spec, dict):
        return camera_from_dict(spec, "source.camera")
    if spec == "auto":
        if folder is not None and (folder / "camera.yaml").exists():
            return load_camera_file(folder / "camera.yaml")
        name = folder.resolve().name.lower() if folder is not None else ""
        for i in (1, 2, 3):
            if f"freiburg{i}" in name or f"fr{i}" in name:
                return KNOWN_CAMERAS[f"freiburg{i}"]
        return KNOWN_CAMERAS["ros_default"]
    if spec in KNOWN_CAMERAS:
        return KNOWN_CAMERAS[spec]
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return load_camera_file(path)
    raise ConfigError(f"source.camera: {unknown_message('camera', spec, [*KNOWN_CAMERAS, 'auto', '<file.yaml>'])}")


@dataclass(frozen=True, eq=False)
class DepthToColor:
    """Registers depth from a separate depth camera to the colour camera (the 7-Scenes-style unregistered case).

    Every depth pixel is back-projected with the depth camera, moved by ``T_color_depth`` and projected into the
    colour camera (with its distortion); where several land on one colour pixel the nearest wins (z-buffer).
    """

    depth_camera: CameraModel
    color_camera: CameraModel
    T_color_depth: NDArray[np.float64]

    def apply(self, depth_m: NDArray[np.float32]) -> NDArray[np.float32]:
        from .geometry import backproject_depth, render_depth, transform_points

        pts, _ = backproject_depth(depth_m, self.depth_camera)
        return render_depth(transform_points(self.T_color_depth, pts), self.color_camera)


def camera_file_of(spec: str | dict[str, Any], folder: Path | None = None) -> Path | None:
    """The camera file a ``source.camera`` value names (``auto``: ``camera.yaml`` in ``folder``), if any."""
    if isinstance(spec, dict) or spec in KNOWN_CAMERAS:
        return None
    path = (folder / "camera.yaml" if folder is not None else None) if spec == "auto" else Path(spec)
    return path if path is not None and path.exists() else None


def _camera_data(spec: str | dict[str, Any], folder: Path | None) -> dict[str, Any]:
    """The mapping behind a ``source.camera`` value: inline, or its camera file's ({} for a named camera)."""
    if isinstance(spec, dict):
        return spec
    path = camera_file_of(spec, folder)
    data = yaml.safe_load(path.read_text()) if path is not None else None
    return data if isinstance(data, dict) else {}


def resolve_depth_latency(spec: str | dict[str, Any], folder: Path | None = None) -> float:
    """The depth stream's latency behind colour (s) a camera file records (``depth_latency_s``), else 0."""
    value = _camera_data(spec, folder).get("depth_latency_s", 0.0)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"camera: depth_latency_s must be a number of seconds, got {value!r}") from None


def resolve_depth_registration(spec: str | dict[str, Any], color: CameraModel, folder: Path | None = None) -> DepthToColor | None:
    """The depth-to-colour registration a camera file describes (``depth_camera`` + ``T_color_depth``), or None
    when depth is already registered to colour (the TUM and Kinect default)."""
    data = _camera_data(spec, folder)
    if "depth_camera" not in data:
        return None
    if "T_color_depth" not in data:
        raise ConfigError("camera: depth_camera needs T_color_depth (4x4, depth camera to colour camera)")
    T = np.asarray(data["T_color_depth"], dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError(f"camera: T_color_depth must be a 4x4 matrix of numbers, got shape {T.shape}")
    depth_cam = camera_from_dict({"depth_scale": color.depth_scale, **data["depth_camera"]}, "camera.depth_camera")
    return DepthToColor(depth_cam, color, T)
