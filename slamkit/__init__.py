"""slamkit: a plugin-based RGB-D SLAM frontend.

The public surface for plugin authors: :data:`hookimpl`, the stage base classes in :mod:`slamkit.stages`,
the value types in :mod:`slamkit.types` and the errors in :mod:`slamkit.errors`.
"""

from ._version import __version__
from .errors import ConfigError, DataError, PluginError, RegistrationError, SlamkitError, SourceError
from .registry import hookimpl
from .stages import (
    Backend,
    FeatureExtractor,
    KeyframePolicy,
    Matcher,
    MotionEstimator,
    PlaceRecognizer,
    PluginConfig,
    Preprocessor,
    Registration,
    Sink,
    Source,
)
from .types import (
    CameraModel,
    Features,
    Matches,
    MotionEstimate,
    PointCloud,
    RegistrationResult,
    RGBDFrame,
    StampedPose,
)

__all__ = [
    "Backend",
    "CameraModel",
    "ConfigError",
    "DataError",
    "FeatureExtractor",
    "Features",
    "KeyframePolicy",
    "Matcher",
    "Matches",
    "MotionEstimate",
    "MotionEstimator",
    "PlaceRecognizer",
    "PluginConfig",
    "PluginError",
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
    "StampedPose",
    "__version__",
    "hookimpl",
]
