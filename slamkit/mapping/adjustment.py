"""Bundle adjustment over the landmarks, beside the pose graph.

How it and the pose graph work together: the pose graph (the backend: ICP odometry, local edges, loop closures,
revisits) places the keyframes during the run. Each new keyframe's features are matched to the landmarks near it
with the graph's current pose, and a local adjustment over the keyframe and those sharing the most landmarks with
it (the others that see those landmarks held fixed, the graph's edges between them beside the landmarks) refines
the landmarks for the next keyframes' matching. At the end, after the graph's own final optimization, one global
adjustment holds every keyframe, every landmark observation and every edge of the graph, started from the graph's
solution: the keyframe poses of the run are its solution. So there is one graph at the end, and the pose graph
alone during the run (its poses are what the tracker and a live view see).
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
from .landmarks import LandmarkMap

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

    def add_keyframe(self, kf: Keyframe, poses: dict[int, F64], edges: list[Measurement]) -> None:
        """Match the keyframe's features to the landmarks near it, make new ones, and adjust locally."""
        if kf.features is None or not len(kf.features):
            return
        s = self.settings
        near = set(range(max(0, kf.kf_id - s.landmark_search_keyframes), kf.kf_id))
        near |= {a for a, b, *_ in edges if b == kf.kf_id} | {b for a, b, *_ in edges if a == kf.kf_id}
        near.discard(kf.kf_id)
        self.landmarks.add_keyframe(kf.kf_id, kf.features, kf.frame, poses, near)
        if s.local_ba_keyframes == 0 or kf.kf_id == 0:
            return
        t0 = time.perf_counter()
        window = {kf.kf_id, *self.landmarks.covisible(kf.kf_id, s.local_ba_keyframes - 1)}
        self._adjust(poses, window, edges, final=False)
        self.local_ms.append((time.perf_counter() - t0) * 1e3)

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
        lp = self.landmarks.problem(poses, adjust, {0}, edges)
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
            "outlier_observations": lm.outliers,
            "local": {"count": len(self.local_ms), "median_ms": round(float(np.median(self.local_ms)), 1),
                      "max_ms": round(float(np.max(self.local_ms)), 1)} if self.local_ms else None,
            "global": self.final, "failed": self.failed,
        }
