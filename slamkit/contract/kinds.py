"""The one table of pipeline stage kinds: each kind's name (its YAML section, ``slamkit plugins --kind`` and
the word errors use), the base class its plugins derive from, how many a pipeline has, and whether it may be
off. The plugin registry, the config sections and the listing all come from it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..core.errors import PluginError, SlamkitError, unknown_message
from .stages import (
    Backend,
    BundleAdjuster,
    FeatureExtractor,
    KeyframePolicy,
    Matcher,
    MotionEstimator,
    PlaceRecognizer,
    Plugin,
    Preprocessor,
    Registration,
    Sink,
    Source,
    SurfaceFusion,
)

__all__ = ["KINDS", "STAGE_KINDS", "StageKind", "call_plugin", "kind_named", "kind_of"]


@dataclass(frozen=True)
class StageKind:
    """``many``: the section is a list of stages, applied in order (may be empty); otherwise one stage, and
    ``optional`` says whether it may be ``null`` (switched off)."""

    name: str
    base: type[Plugin[Any]]
    many: bool
    optional: bool
    summary: str


#: in pipeline order
STAGE_KINDS: tuple[StageKind, ...] = (
    StageKind("source", Source, False, False, "recordings, datasets and devices"),
    StageKind("preprocess", Preprocessor, True, True, "depth filters and corrections, in order"),
    StageKind("features", FeatureExtractor, False, True, "keypoints and descriptors, lifted to 3D"),
    StageKind("matcher", Matcher, False, True, "descriptor correspondences"),
    StageKind("estimator", MotionEstimator, False, True, "outlier rejection and initial motion"),
    StageKind("registration", Registration, False, True, "ICP variants refining the motion on the depth"),
    StageKind("keyframes", KeyframePolicy, False, False, "when a frame becomes the keyframe"),
    StageKind("backend", Backend, False, False, "pose-graph optimization"),
    StageKind("loop_closure", PlaceRecognizer, False, True, "loop-closure candidates by appearance"),
    StageKind("bundle_adjustment", BundleAdjuster, False, True, "landmarks refining the keyframe poses (local and global)"),
    StageKind("surface", SurfaceFusion, False, True, "the surface fused at the graph's poses (a mesh)"),
    StageKind("sinks", Sink, True, True, "receivers of every tracked frame (exporters, viewers)"),
)

KINDS: dict[str, StageKind] = {k.name: k for k in STAGE_KINDS}


def kind_named(name: str) -> StageKind:
    try:
        return KINDS[name]
    except KeyError:
        raise PluginError(unknown_message("plugin kind", name, KINDS)) from None


def kind_of(cls: type) -> StageKind | None:
    """The kind of a plugin class: the stage base it derives from (None when it derives from none)."""
    return next((k for k in STAGE_KINDS if issubclass(cls, k.base)), None)


def call_plugin(plugin: Plugin[Any], method: str, *args: Any, **kwargs: Any) -> Any:
    """``plugin.method(*args, **kwargs)``; an unexpected exception becomes a PluginError that names the plugin's
    kind, its name and the method (the original, with its traceback, is the error's cause)."""
    try:
        return getattr(plugin, method)(*args, **kwargs)
    except SlamkitError:
        raise
    except Exception as exc:
        kind = kind_of(type(plugin))
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise PluginError(f"{kind.name if kind else 'plugin'} plugin {type(plugin).name!r} raised in {method}(): "
                          f"{type(exc).__name__}: {first_line}") from exc
