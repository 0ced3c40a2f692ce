"""The keyframe pose graph: the backend plugin's graph, plus the segments tracking restarts begin and the
verified edges that join them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..contract.kinds import call_plugin
from ..contract.stages import Backend
from ..frontend.keyframe import Edge, Keyframe

__all__ = ["PoseGraph"]

F64 = NDArray[np.float64]


class PoseGraph:
    """Keyframes and their edges in the backend, and a union-find of the segments: the first verified edge between
    two segments (a loop, a return, a local edge) is a "join" and merges them. Used from the mapper's thread
    alone."""

    def __init__(self, backend: Backend[Any]) -> None:
        self.backend = backend
        self._segment: dict[int, int] = {}  # keyframe -> segment
        self._joined: dict[int, int] = {}  # segment -> the segment it was joined to (union-find parents)
        self.joins: list[dict[str, Any]] = []
        self._revisit_pairs: set[tuple[int, int]] = set()
        self.revisits = 0
        #: every edge as the backend received it, (a, b, T_a_b, information, kind), in the order added
        self.measurements: list[tuple[int, int, F64, F64, str]] = []

    @property
    def edges(self) -> list[tuple[int, int, str]]:
        """(a, b, kind) of every edge, in the order added (a live view draws them)."""
        return [(a, b, kind) for a, b, _, _, kind in self.measurements]

    def add_keyframe(self, kf: Keyframe) -> None:
        """The keyframe and its edge to the keyframe it was tracked from (a "segment" edge, without measurement,
        where it begins a segment)."""
        call_plugin(self.backend, "add_keyframe", kf.kf_id, kf.T_world_kf)
        self._segment[kf.kf_id] = kf.segment
        if kf.kf_id == 0:
            return
        assert kf.T_prev_kf is not None and kf.ref_id is not None
        if kf.information is None:  # a new segment: placed where tracking was lost, no measurement
            self._add(kf.ref_id, kf.kf_id, kf.T_prev_kf, np.zeros((6, 6)), "segment")
        else:
            self._add(kf.ref_id, kf.kf_id, kf.T_prev_kf, kf.information, "odometry")

    def preload(self, keyframes: list[Keyframe], edges: list[tuple[int, int, F64, F64, str]]) -> None:
        """Saved keyframes (their segments are joined groups already) and the edges between them."""
        for kf in keyframes:
            call_plugin(self.backend, "add_keyframe", kf.kf_id, kf.T_world_kf)
            self._segment[kf.kf_id] = kf.segment
        for a, b, T_a_b, information, kind in edges:
            self._add(a, b, T_a_b, information, kind)

    def hold(self, kf_id: int) -> None:
        call_plugin(self.backend, "hold", kf_id)

    def add_verified(self, a: int, b: int, T_a_b: F64, information: F64, kind: str) -> None:
        """A verified edge of ``kind`` ("local", "loop", "revisit"), or "join" if it is the first between the two
        keyframes' segments."""
        self._add(a, b, T_a_b, information, self._kind(a, b, kind))

    def _add(self, a: int, b: int, T_a_b: F64, information: F64, kind: str) -> None:
        call_plugin(self.backend, "add_edge", a, b, T_a_b, information, kind)
        self.measurements.append((a, b, T_a_b, information, kind))

    def add_revisit(self, edge: Edge) -> None:
        """One edge per pair of keyframes: a camera going back and forth returns between the same two again and
        again, and repeating the edge would only grow the graph (and overweight that pair)."""
        self.revisits += 1
        pair = (min(edge.a, edge.b), max(edge.a, edge.b))
        if pair in self._revisit_pairs:
            return
        self._revisit_pairs.add(pair)
        self.add_verified(edge.a, edge.b, edge.T_a_b, edge.information, edge.kind)
        call_plugin(self.backend, "update")

    def group(self, segment: int) -> int:
        """The segment a segment was joined into (itself if none)."""
        while self._joined.get(segment, segment) != segment:
            segment = self._joined[segment]
        return segment

    def group_of(self, kf_id: int) -> int:
        return self.group(self._segment[kf_id])

    def _kind(self, a: int, b: int, kind: str) -> str:
        ga, gb = self.group_of(a), self.group_of(b)
        if ga == gb:
            return kind
        self._joined[max(ga, gb)] = min(ga, gb)
        self.joins.append({"segments": sorted((self._segment[a], self._segment[b])), "keyframes": [a, b], "by": kind})
        return "join"

    def segments_summary(self, main: int) -> list[dict[str, Any]]:
        """Per segment: its first keyframe, how many keyframes it has, and whether it is in the map (joined to
        the group ``main``) or only placed where tracking was lost."""
        out = []
        for seg in sorted(set(self._segment.values())):
            kfs = [k for k, s in self._segment.items() if s == seg]
            out.append({"segment": seg, "first_keyframe": min(kfs), "keyframes": len(kfs), "in_map": self.group(seg) == main})
        return out

    # -- the backend -------------------------------------------------------------------------------------
    def update(self) -> None:
        call_plugin(self.backend, "update")

    def poses(self) -> dict[int, F64]:
        poses: dict[int, F64] = call_plugin(self.backend, "poses")
        return poses

    def finalize(self) -> dict[int, F64]:
        poses: dict[int, F64] = call_plugin(self.backend, "finalize")
        return poses

    def save(self, path: Path) -> Path | None:
        saved: Path | None = call_plugin(self.backend, "save", path)
        return saved

    def edge_residuals(self) -> list[dict[str, Any]]:
        residuals: list[dict[str, Any]] = call_plugin(self.backend, "edge_residuals")
        return residuals
