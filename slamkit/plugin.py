"""Everything a plugin may use, in one module: the plugin contract, the value types, and the helpers that keep
third-party stages consistent with the built-in ones.

Built-in plugins import only this module (an import-linter contract checks it), so a third-party package can do
whatever they do:

- the contract: ``hookimpl``, ``PluginRegistry``, the stage bases, ``PluginConfig``, the errors;
- the settings every ICP variant (``IcpSettings``) and feature extractor (``FeatureSettings``) shares:
  derive a plugin's config from them, and a variant change in a comparison keeps them;
- depth to points with the rolling shutter undone (``frame_points``, ``organized_points``,
  ``lift_frame_pixels``), and the plain back-projection and projection helpers;
- information matrices in the pose graph's convention (``icp_information``, ``feature_information``);
- rigid-body helpers (``umeyama``, ``se3_inverse``, ...), the sensor noise model (``kinect_sigma_z``);
- for sources: camera resolution (``resolve_camera`` and friends), TUM trajectories (``read_tum``),
  timestamp association (``associate``) and slamkit's MCAP topics.
"""

from __future__ import annotations

from .contract.registry import PluginRegistry, hookimpl
from .contract.settings import REFERENCE_WIDTH, FeatureSettings, IcpSettings, SourceSettings
from .contract.stages import (
    Backend,
    BundleAdjuster,
    FeatureExtractor,
    KeyframePolicy,
    Matcher,
    MotionEstimator,
    PlaceRecognizer,
    Plugin,
    PluginConfig,
    Preprocessor,
    Registration,
    Sink,
    Source,
)
from .core.camera import KINECT_DEPTH_READOUT_S, KNOWN_CAMERAS, CameraChoice, DepthToColor, camera_from_dict, check_camera, depth_model_text
from .core.errors import ConfigError, DataError, PluginError, RegistrationError, SlamkitError, SourceError
from .core.evaluation import associate
from .core.geometry import (
    quat_xyzw_from_rotation,
    rotation_angle_deg,
    se3,
    se3_from_vector,
    se3_inverse,
    transform_points,
    umeyama,
    voxel_downsample,
    voxel_keys,
)
from .core.information import feature_information, icp_information
from .core.projection import (
    backproject_depth,
    deskew_points,
    frame_points,
    lift_frame_pixels,
    lift_pixels,
    normalized_pixels,
    organized_normals,
    organized_points,
    pixel_rays,
    project_points,
    render_depth,
)
from .core.sensor import apply_depth_model, correct_disparity, kinect_sigma_z
from .core.text import read_text, read_yaml
from .core.types import (
    BundleProblem,
    BundleSolution,
    CameraModel,
    Features,
    Matches,
    MotionEstimate,
    PointCloud,
    RegistrationResult,
    RGBDFrame,
    StampedPose,
    UnreadableFrame,
)
from .core.vocabulary import Vocabulary, bow_vector
from .io.camera_files import CameraSpec, choose_camera, resolve_camera, resolve_depth_latency, resolve_depth_registration
from .io.images import ImageSizeError, decode_image, image_size
from .io.mcap_format import CALIBRATION_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, GT_TOPIC, camera_from_calibration
from .io.trajectory import read_tum

__all__ = [
    "CALIBRATION_TOPIC",
    "COLOR_TOPIC",
    "DEPTH_TOPIC",
    "GT_TOPIC",
    "KINECT_DEPTH_READOUT_S",
    "KNOWN_CAMERAS",
    "REFERENCE_WIDTH",
    "Backend",
    "BundleAdjuster",
    "BundleProblem",
    "BundleSolution",
    "CameraChoice",
    "CameraModel",
    "CameraSpec",
    "ConfigError",
    "DataError",
    "DepthToColor",
    "FeatureExtractor",
    "FeatureSettings",
    "Features",
    "IcpSettings",
    "ImageSizeError",
    "KeyframePolicy",
    "Matcher",
    "Matches",
    "MotionEstimate",
    "MotionEstimator",
    "PlaceRecognizer",
    "Plugin",
    "PluginConfig",
    "PluginError",
    "PluginRegistry",
    "PointCloud",
    "Preprocessor",
    "RGBDFrame",
    "Registration",
    "RegistrationError",
    "RegistrationResult",
    "Sink",
    "SlamkitError",
    "Source",
    "SourceError",
    "SourceSettings",
    "StampedPose",
    "UnreadableFrame",
    "Vocabulary",
    "apply_depth_model",
    "associate",
    "backproject_depth",
    "bow_vector",
    "camera_from_calibration",
    "camera_from_dict",
    "check_camera",
    "choose_camera",
    "correct_disparity",
    "decode_image",
    "depth_model_text",
    "deskew_points",
    "feature_information",
    "frame_points",
    "hookimpl",
    "icp_information",
    "image_size",
    "kinect_sigma_z",
    "lift_frame_pixels",
    "lift_pixels",
    "normalized_pixels",
    "organized_normals",
    "organized_points",
    "pixel_rays",
    "project_points",
    "quat_xyzw_from_rotation",
    "read_text",
    "read_tum",
    "read_yaml",
    "render_depth",
    "resolve_camera",
    "resolve_depth_latency",
    "resolve_depth_registration",
    "rotation_angle_deg",
    "se3",
    "se3_from_vector",
    "se3_inverse",
    "transform_points",
    "umeyama",
    "voxel_downsample",
    "voxel_keys",
]
