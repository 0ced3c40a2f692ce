"""Bundle adjustment over the landmarks, beside the pose graph.

How it and the pose graph work together: the pose graph (the backend: ICP odometry, local edges, loop closures,
revisits) places the keyframes during the run. Each new keyframe's features are matched to the landmarks near it
with the graph's current pose, and a local adjustment over the keyframe and those sharing the most landmarks with
it (the others that see those landmarks held fixed, the graph's edges between them beside the landmarks) refines
the landmarks for the next keyframes' matching. At the end, after the graph's own final optimization, one global
adjustment holds every keyframe, every landmark observation and every edge of the graph, started from the graph's
solution: the keyframe poses of the run are its solution. So there is one graph at the end, and the pose graph
alone during the run (its poses are what the tracker and a live view see).

In a saved map the saved landmarks are loaded with the saved keyframes (those the file has none for, a session
mapped without adjustment, are associated as if they had just been made), so that a new session's keyframes find
them again and both sessions' keyframes are adjusted together; in a localization session the saved keyframes stay
where they are.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..contract.kinds import call_plugin
from ..contract.settings import MappingSettings
from ..contract.stages import BundleAdjuster
from ..core.errors import RegistrationError
from ..core.types import BundleSolution
from ..frontend.keyframe import Keyframe
from .landmarks import LandmarkMap, LandmarkRows

__all__ = ["Adjustment"]

F64 = NDArray[np.float64]
Measurement = tuple[int, int, F64, F64, str]


class Adjustment:
    """The landmarks and the bundle adjuster that refines them with the keyframes; used from the mapper's thread."""

    def __init__(self, adjuster: BundleAdjuster[Any], settings: MappingSettings) -> None:
        self.adjuster, self.settings = adjuster, settings
        self.landmarks = LandmarkMap(settings)
        self.local_ms: list[float] = []
        self.failed: list[str] = []
        self.final: dict[str, Any] | None = None
        #: a saved map's keyframes in a localization session: held where they are, and their landmarks adjusted
        #: only where a new keyframe sees them (keyframe 0, the gauge, is held in every adjustment)
        self.held: set[int] = set()
        self.saved = 0  # the saved map's keyframes are 0 .. saved - 1

    def preload(self, keyframes: list[Keyframe], rows: LandmarkRows, poses: dict[int, F64], edges: list[Measurement],
                hold: bool) -> None:
        """A saved map's keyframes (their poses ``poses``, their ``edges``) and the landmarks ``rows`` of the file;
        the keyframes the file has no observation of are associated in id order. ``hold``: they stay put."""
        if keyframes:
            self.landmarks.load(rows, {kf.kf_id: kf.features for kf in keyframes if kf.features is not None},
                                keyframes[0].frame.camera)
        observed = set(np.unique(rows.o_kf).tolist())
        for kf in keyframes:
            if kf.kf_id not in observed:
                self._associate(kf, poses, edges)
        self.saved = len(keyframes)
        if hold:
            self.held |= {kf.kf_id for kf in keyframes}

    def add_keyframe(self, kf: Keyframe, poses: dict[int, F64], edges: list[Measurement]) -> None:
        """Match the keyframe's features to the landmarks near it, make new ones, and adjust locally."""
        if not self._associate(kf, poses, edges):
            return
        s = self.settings
        if s.local_ba_keyframes == 0 or kf.kf_id == 0:
            return
        t0 = time.perf_counter()
        window = {kf.kf_id, *self.landmarks.covisible(kf.kf_id, s.local_ba_keyframes - 1)}
        self._adjust(poses, window, edges, final=False)
        self.local_ms.append((time.perf_counter() - t0) * 1e3)

    def _associate(self, kf: Keyframe, poses: dict[int, F64], edges: list[Measurement]) -> bool:
        """The keyframe's features matched to the landmarks of the keyframes near it (recent ones, and those an edge
        joins it to), the rest made landmarks; False where it has no features."""
        if kf.features is None or not len(kf.features):
            return False
        near = set(range(max(0, kf.kf_id - self.settings.landmark_search_keyframes), kf.kf_id))
        near |= {a for a, b, *_ in edges if b == kf.kf_id} | {b for a, b, *_ in edges if a == kf.kf_id}
        near.discard(kf.kf_id)
        self.landmarks.add_keyframe(kf.kf_id, kf.features, kf.frame, poses, near)
        return True

    def finish(self, poses: dict[int, F64], edges: list[Measurement]) -> dict[int, F64]:
        """The global adjustment from the graph's final ``poses``: the adjusted poses (``poses`` where it fails)."""
        t0 = time.perf_counter()
        solution = self._adjust(poses, set(poses), edges, final=True)
        if solution is None:
            return poses
        self.final = {"ms": round((time.perf_counter() - t0) * 1e3, 1), "keyframes": len(solution.poses),
                      "iterations": solution.iterations, "initial_error": round(solution.initial_error, 1),
                      "final_error": round(solution.final_error, 1),
                      "inlier_fraction": round(float(solution.inliers.mean()), 4) if len(solution.inliers) else None}
        return {**poses, **solution.poses}

    def _adjust(self, poses: dict[int, F64], adjust: set[int], edges: list[Measurement], *,
                final: bool) -> BundleSolution | None:
        lp = self.landmarks.problem(poses, adjust - self.held, self.held | {0}, edges)
        if lp is None:
            return None
        try:
            solution: BundleSolution = call_plugin(self.adjuster, "adjust", lp.problem, final=final)
        except RegistrationError as exc:
            self.failed.append(f"{'global' if final else 'local'}: {exc}")
            return None
        self.landmarks.apply(lp, solution, poses)
        return solution

    def summary(self) -> dict[str, Any]:
        lm = self.landmarks
        return {
            "landmarks": len(lm), "observations": lm.n_observations, "bytes": lm.nbytes, "culled": lm.culled,
            "outlier_observations": lm.outliers, **self._across_sessions(),
            "local": {"count": len(self.local_ms), "median_ms": round(float(np.median(self.local_ms)), 1),
                      "max_ms": round(float(np.max(self.local_ms)), 1)} if self.local_ms else None,
            "global": self.final, "failed": self.failed,
        }

    def _across_sessions(self) -> dict[str, Any]:
        """In a saved map: its keyframes' landmarks found again by the new keyframes, and those observations."""
        if not self.saved:
            return {}
        lm = self.landmarks
        again = (lm.o_kf >= self.saved) & (lm.anchor[lm.o_lm] < self.saved)
        return {"saved_keyframes": self.saved, "saved_landmarks_found": len(np.unique(lm.o_lm[again])),
                "observations_of_saved_landmarks": int(again.sum())}
