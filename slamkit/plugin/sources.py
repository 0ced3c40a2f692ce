"""For a source plugin: the camera (from a camera file, a preset or a guess, said as a ``CameraChoice``), images
read safely (their size checked before they are decoded), colour-depth registration, TUM trajectories and
timestamp association, text files read as one, and slamkit's MCAP topics. For a sink writing poses:
``quat_xyzw_from_rotation``."""

from __future__ import annotations

from ..core.camera import CameraChoice, DepthToColor
from ..core.evaluation import associate
from ..core.geometry import quat_xyzw_from_rotation
from ..core.projection import pixel_rays
from ..core.text import read_text, read_yaml
from ..io.camera_files import (
    CameraSpec,
    choose_camera,
    given_depth_latency,
    resolve_camera,
    resolve_depth_latency,
    resolve_depth_registration,
)
from ..io.images import ImageSizeError, decode_image, image_size
from ..io.mcap_format import CALIBRATION_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, GT_TOPIC, camera_from_calibration
from ..io.trajectory import read_tum

__all__ = [
    "CALIBRATION_TOPIC",
    "COLOR_TOPIC",
    "DEPTH_TOPIC",
    "GT_TOPIC",
    "CameraChoice",
    "CameraSpec",
    "DepthToColor",
    "ImageSizeError",
    "associate",
    "camera_from_calibration",
    "choose_camera",
    "decode_image",
    "given_depth_latency",
    "image_size",
    "pixel_rays",
    "quat_xyzw_from_rotation",
    "read_text",
    "read_tum",
    "read_yaml",
    "resolve_camera",
    "resolve_depth_latency",
    "resolve_depth_registration",
]
