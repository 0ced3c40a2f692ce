"""Camera files and ``source.camera`` values: a known calibration's name, a camera-file path, an inline mapping,
or ``auto`` (the recording folder's ``camera.yaml``, else a TUM calibration named in the folder's name).

A camera file is YAML with the keys of a camera mapping (``slamkit.core.camera``); besides the camera it can
hold the depth stream's latency (``depth_latency_s``), the registration of a separate depth camera
(``depth_camera`` + ``T_color_depth``) and a depth correction (``depth_correction``). Every source accepts one
through its ``camera`` option.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.camera import KNOWN_CAMERAS, CameraChoice, DepthToColor, camera_from_dict, camera_to_dict
from ..core.errors import ConfigError, unknown_message
from ..core.text import read_yaml
from ..core.types import CameraModel

__all__ = [
    "CameraSpec",
    "camera_file_of",
    "choose_camera",
    "given_depth_latency",
    "load_camera_file",
    "resolve_camera",
    "resolve_depth_latency",
    "resolve_depth_registration",
    "write_camera_key",
]

#: what a source's ``camera`` option holds
CameraSpec = str | dict[str, Any]


def load_camera_file(path: Path) -> CameraModel:
    return _from_file(path).camera


def choose_camera(spec: CameraSpec, folder: Path | None = None) -> CameraChoice:
    """The camera a ``source.camera`` value names, and where it came from: a known name, a camera-file path, an inline
    mapping, or ``auto``: ``camera.yaml`` inside ``folder`` if present, else a TUM calibration whose name (or
    ``fr1``/``fr2``/``fr3``) appears in the folder name, else the ROS default (those two are guesses)."""
    if isinstance(spec, dict):
        return CameraChoice(camera_from_dict(spec, "source.camera"), "source.camera, inline", mapping=spec)
    if spec == "auto":
        if folder is not None and (folder / "camera.yaml").exists():
            return _from_file(folder / "camera.yaml")
        name = folder.resolve().name if folder is not None else ""
        for i in (1, 2, 3):
            if f"freiburg{i}" in name.lower() or f"fr{i}" in name.lower():
                return CameraChoice(KNOWN_CAMERAS[f"freiburg{i}"], f"the TUM freiburg{i} calibration, guessed from the "
                                    f"folder's name {name!r}", guessed=True)
        where = f"{folder} has no camera.yaml and no freiburg1/2/3 in its name" if folder is not None else "no camera given"
        return CameraChoice(KNOWN_CAMERAS["ros_default"], f"the ROS default camera, guessed: {where}", guessed=True)
    if spec in KNOWN_CAMERAS:
        return CameraChoice(KNOWN_CAMERAS[spec], f"the {spec} calibration (source.camera)")
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return _from_file(path)
    raise ConfigError(f"source.camera: {unknown_message('camera', spec, [*KNOWN_CAMERAS, 'auto', '<file.yaml>'])}")


def _from_file(path: Path) -> CameraChoice:
    data = read_yaml(path, "camera file", ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"camera file {path}: expected a mapping of camera values")
    return CameraChoice(camera_from_dict(data, f"camera file {path}"), f"camera file {path.resolve()}", mapping=data)


def resolve_camera(spec: CameraSpec, folder: Path | None = None) -> CameraModel:
    """The camera of :func:`choose_camera`."""
    return choose_camera(spec, folder).camera


def camera_file_of(spec: CameraSpec, folder: Path | None = None) -> Path | None:
    """The camera file a ``source.camera`` value names (``auto``: ``camera.yaml`` in ``folder``), if any."""
    if isinstance(spec, dict) or spec in KNOWN_CAMERAS:
        return None
    path = (folder / "camera.yaml" if folder is not None else None) if spec == "auto" else Path(spec)
    return path if path is not None and path.exists() else None


def _camera_data(spec: CameraSpec, folder: Path | None) -> dict[str, Any]:
    """The mapping behind a ``source.camera`` value: inline, or its camera file's ({} for a named camera)."""
    if isinstance(spec, dict):
        return spec
    path = camera_file_of(spec, folder)
    data = read_yaml(path, "camera file", ConfigError) if path is not None else None
    return data if isinstance(data, dict) else {}


def resolve_depth_latency(spec: CameraSpec, folder: Path | None = None) -> float:
    """The depth stream's latency behind colour (s) a camera file records (``depth_latency_s``), else 0."""
    return given_depth_latency(spec, folder) or 0.0


def given_depth_latency(spec: CameraSpec, folder: Path | None = None) -> float | None:
    """The depth stream's latency behind colour (s) a camera file records (``depth_latency_s``), else None."""
    value = _camera_data(spec, folder).get("depth_latency_s")
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"camera: depth_latency_s must be a number of seconds, got {value!r}") from None


def resolve_depth_registration(spec: CameraSpec, color: CameraModel, folder: Path | None = None) -> DepthToColor | None:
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


def write_camera_key(path: Path, key: str, value: Any, camera: CameraModel) -> Path:
    """Set ``key`` in the camera file ``path``, creating it from ``camera`` (the recording's) if it is not there."""
    data = read_yaml(path, "camera file", ConfigError) if path.exists() else camera_to_dict(camera)
    if not isinstance(data, dict):
        raise ConfigError(f"camera file {path}: expected a mapping of camera values")
    data[key] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
