"""The plugin contract: every hook slamkit calls, grouped by pipeline stage.

A plugin module (registered under the ``slamkit.plugins`` entry-point group) implements any of these with
``@slamkit.hookimpl`` and adds its classes to the typed registry it receives::

    @hookimpl
    def slamkit_register_features(registry):
        registry.add(MyDetector)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from .registry import Registry
    from .stages import (
        Backend,
        FeatureExtractor,
        KeyframePolicy,
        Matcher,
        MotionEstimator,
        PlaceRecognizer,
        Preprocessor,
        Registration,
        Sink,
        Source,
    )

PROJECT = "slamkit"
hookspec = pluggy.HookspecMarker(PROJECT)


# -- input -----------------------------------------------------------------------------------------------
@hookspec
def slamkit_register_sources(registry: Registry[Source]) -> None:
    """Add :class:`~slamkit.stages.Source` classes (datasets, recordings, devices)."""


@hookspec
def slamkit_register_preprocessors(registry: Registry[Preprocessor]) -> None:
    """Add :class:`~slamkit.stages.Preprocessor` classes (depth filtering, downsampling)."""


# -- front end: features ---------------------------------------------------------------------------------
@hookspec
def slamkit_register_features(registry: Registry[FeatureExtractor]) -> None:
    """Add :class:`~slamkit.stages.FeatureExtractor` classes."""


@hookspec
def slamkit_register_matchers(registry: Registry[Matcher]) -> None:
    """Add :class:`~slamkit.stages.Matcher` classes."""


@hookspec
def slamkit_register_estimators(registry: Registry[MotionEstimator]) -> None:
    """Add :class:`~slamkit.stages.MotionEstimator` classes (outlier rejection, initial motion)."""


# -- front end: dense registration -----------------------------------------------------------------------
@hookspec
def slamkit_register_registrations(registry: Registry[Registration]) -> None:
    """Add :class:`~slamkit.stages.Registration` classes (ICP variants)."""


# -- mapping: keyframes, pose graph, loop closure ---------------------------------------------------------
@hookspec
def slamkit_register_keyframe_policies(registry: Registry[KeyframePolicy]) -> None:
    """Add :class:`~slamkit.stages.KeyframePolicy` classes."""


@hookspec
def slamkit_register_backends(registry: Registry[Backend]) -> None:
    """Add :class:`~slamkit.stages.Backend` classes (pose-graph optimizers)."""


@hookspec
def slamkit_register_place_recognizers(registry: Registry[PlaceRecognizer]) -> None:
    """Add :class:`~slamkit.stages.PlaceRecognizer` classes (loop-closure candidate search)."""


# -- output ----------------------------------------------------------------------------------------------
@hookspec
def slamkit_register_sinks(registry: Registry[Sink]) -> None:
    """Add :class:`~slamkit.stages.Sink` classes (exporters, visualizers)."""
