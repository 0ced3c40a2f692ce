"""Keyframes: the frames later frames register to, and the index of earlier ones the tracker searches."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ..core.types import Features, RGBDFrame

__all__ = ["Edge", "Keyframe", "KeyframeIds", "KeyframeIndex"]

F64 = NDArray[np.float64]


@dataclass
class Keyframe:
    """A frame later frames register to; ``T_prev_kf`` and ``information`` describe its odometry edge to
    keyframe ``ref_id`` (the previous keyframe, or the earlier one tracking was re-localized against).

    ``segment``: tracking restarts after it stays lost, and each restart begins a segment, whose first keyframe's
    edge to ``ref_id`` is no measurement (``information`` is None) but where tracking was lost."""

    kf_id: int
    frame: RGBDFrame
    features: Features | None
    prepared: Any
    T_world_kf: F64
    T_prev_kf: F64 | None = None
    information: F64 | None = None
    ref_id: int | None = None
    segment: int = 0


@dataclass(frozen=True, eq=False)
class Edge:
    """A measured relative pose between two keyframes for the pose graph (``T_a_b`` maps points of ``b`` into
    ``a``; ``information`` as ``slamkit.core.information`` defines it)."""

    a: int
    b: int
    T_a_b: F64
    information: F64
    kind: str


class KeyframeIds:
    """The ids new keyframes and segments take: one sequence per map (after a saved map's, where a run goes on from
    one), shared by every tracker that tracks in it (the robots of ``slamkit serve --map``)."""

    def __init__(self, first_keyframe: int = 0, first_segment: int = 0) -> None:
        self._keyframe, self._segment = first_keyframe, first_segment
        self._lock = threading.Lock()

    def keyframe(self) -> int:
        with self._lock:
            self._keyframe += 1
            return self._keyframe - 1

    def segment(self) -> int:
        with self._lock:
            self._segment += 1
            return self._segment - 1


class KeyframeIndex(Protocol):
    """The earlier keyframes, as the tracker searches them (the mapper's keyframe store implements it)."""

    def nearest(self, T_world_cam: F64, segment: int, n: int = 3) -> list[Keyframe]:
        """The ``n`` keyframes of ``segment`` whose tracked poses are nearest to ``T_world_cam``, nearest first."""
        ...

    def __len__(self) -> int:
        """How many keyframes it holds (a saved map's, other trackers')."""
        ...

    def pose(self, kf_id: int) -> F64:
        """Keyframe ``kf_id``'s pose as tracked (or as a saved map has it)."""
        ...

    def look_alike(self, frame: RGBDFrame, features: Features | None, k: int) -> list[tuple[Keyframe, float]] | None:
        """Up to ``k`` keyframes that look most like ``frame``, with their similarity in [0, 1], best first; None
        where the index has no place recognizer (nothing to relocalize by)."""
        ...

    def touch(self, kf_id: int) -> None:
        """``kf_id`` is about to be registered against: keep its registration structures in memory."""
        ...
