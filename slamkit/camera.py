"""Camera files and the known calibrations of common RGB-D datasets.

A camera file is YAML with ``width, height, fx, fy, cx, cy`` and optional ``distortion`` (k1 k2 p1 p2 k3)
and ``depth_scale`` (raw units per metre). Every source accepts one through its ``camera`` option.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .registry import unknown_message
from .types import CameraModel

__all__ = ["KNOWN_CAMERAS", "camera_from_dict", "camera_to_dict", "load_camera_file", "resolve_camera"]

#: TUM RGB-D benchmark calibrations (640x480, depth PNG value / 5000 = metres) and the ROS default.
KNOWN_CAMERAS: dict[str, CameraModel] = {
    "freiburg1": CameraModel(640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633), 5000.0),
    "freiburg2": CameraModel(640, 480, 520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172), 5000.0),
    "freiburg3": CameraModel(640, 480, 535.4, 539.2, 320.1, 247.6, (), 5000.0),
    "ros_default": CameraModel(640, 480, 525.0, 525.0, 319.5, 239.5, (), 5000.0),
}

_FIELDS = ("width", "height", "fx", "fy", "cx", "cy")


def camera_from_dict(data: dict[str, Any], where: str) -> CameraModel:
    missing = [k for k in _FIELDS if k not in data]
    if missing:
        raise ConfigError(f"{where}: camera is missing {', '.join(missing)}")
    unknown = set(data) - {*_FIELDS, "distortion", "depth_scale", "depth_correction"}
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
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: camera values must be numbers ({exc})") from None
    if cam.width <= 0 or cam.height <= 0 or cam.fx <= 0 or cam.fy <= 0 or cam.depth_scale <= 0:
        raise ConfigError(f"{where}: camera size, focal lengths and depth_scale must be positive")
    return cam


def camera_to_dict(cam: CameraModel) -> dict[str, Any]:
    return {
        "width": cam.width,
        "height": cam.height,
        "fx": cam.fx,
        "fy": cam.fy,
        "cx": cam.cx,
        "cy": cam.cy,
        "distortion": list(cam.distortion),
        "depth_scale": cam.depth_scale,
    }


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
