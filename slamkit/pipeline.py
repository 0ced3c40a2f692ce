"""Frame-to-frame RGB-D odometry composed from the configured stage plugins.

For each frame: preprocess -> features -> match against the reference frame -> outlier rejection and
initial motion -> ICP refinement seeded with it -> chain the relative pose onto the reference's pose.
A frame that cannot be registered keeps no pose (it is reported, never invented), and the next frame is
registered against the last frame that was tracked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import ResolvedConfig
from .errors import PluginError, SlamkitError
from .stages import FeatureExtractor, Matcher, MotionEstimator, Preprocessor, Registration
from .types import Features, MotionEstimate, RegistrationResult, RGBDFrame

__all__ = ["FrameResult", "Odometry"]


@dataclass
class _Reference:
    frame: RGBDFrame
    features: Features | None
    prepared: Any
    T_world_cam: NDArray[np.float64]


@dataclass
class FrameResult:
    """What the odometry decided for one frame; ``record`` is its row in ``stats.json``."""

    frame: RGBDFrame
    T_world_cam: NDArray[np.float64] | None
    record: dict[str, Any] = field(default_factory=dict)

    @property
    def tracked(self) -> bool:
        return self.T_world_cam is not None


class _Timer:
    def __init__(self, timings: dict[str, float]) -> None:
        self.timings = timings

    def __call__(self, stage: str) -> _Stage:
        return _Stage(self.timings, stage)


class _Stage:
    def __init__(self, timings: dict[str, float], stage: str) -> None:
        self.timings, self.stage = timings, stage

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.timings[self.stage] = self.timings.get(self.stage, 0.0) + (time.perf_counter() - self.t0) * 1e3


def _call(plugin: Any, kind: str, method: str, *args: Any) -> Any:
    """Run a plugin method; an unexpected exception becomes a PluginError that names the plugin."""
    try:
        return getattr(plugin, method)(*args)
    except SlamkitError:
        raise
    except Exception as exc:
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise PluginError(
            f"{kind} plugin {type(plugin).name!r} raised in {method}(): {type(exc).__name__}: {first_line}"
        ) from exc


class Odometry:
    """Stateful frame-to-frame tracker. Feed frames in time order to :meth:`process`."""

    def __init__(self, config: ResolvedConfig) -> None:
        self.settings = config.pipeline
        self.preprocessors: list[Preprocessor] = [s.build() for s in config.stage_list("preprocess")]  # type: ignore[misc]
        self.features: FeatureExtractor | None = _build(config, "features")  # type: ignore[assignment]
        self.matcher: Matcher | None = _build(config, "matcher") if self.features else None  # type: ignore[assignment]
        self.estimator: MotionEstimator | None = _build(config, "estimator") if self.features else None  # type: ignore[assignment]
        self.registration: Registration | None = _build(config, "registration")  # type: ignore[assignment]
        self._ref: _Reference | None = None
        self._velocity = np.eye(4)  # last accepted relative motion T_prev_cur

    def process(self, frame: RGBDFrame) -> FrameResult:
        timings: dict[str, float] = {}
        timed = _Timer(timings)
        rec: dict[str, Any] = {"index": frame.index, "timestamp": frame.timestamp}

        with timed("preprocess"):
            for p in self.preprocessors:
                frame = _call(p, "preprocessor", "apply", frame)
        n_valid = int(np.count_nonzero(frame.depth_m > 0))
        rec["valid_depth"] = n_valid / frame.depth_m.size
        feats = None
        if self.features is not None:
            with timed("features"):
                feats = _call(self.features, "features", "extract", frame)
            rec["n_keypoints"] = len(feats)
        prepared = None
        if self.registration is not None and n_valid:
            with timed("icp_prepare"):
                prepared = _call(self.registration, "registration", "prepare", frame)

        ref = self._ref
        if ref is None:
            if n_valid == 0:
                return self._fail(frame, rec, timings, "no valid depth in the first frame")
            T_world_cam = np.eye(4)
            rec.update(status="ok", method="first_frame")
            self._ref = _Reference(frame, feats, prepared, T_world_cam)
            rec["timings_ms"] = timings
            return FrameResult(frame, T_world_cam, rec)
        if n_valid == 0:
            return self._fail(frame, rec, timings, "no valid depth")

        estimate: MotionEstimate | None = None
        correspondences = None
        if feats is not None and ref.features is not None:
            assert self.matcher is not None and self.estimator is not None
            with timed("matching"):
                matches = _call(self.matcher, "matcher", "match", feats, ref.features)
            rec["n_matches"] = len(matches)
            with timed("estimation"):
                estimate = _call(self.estimator, "estimator", "estimate", feats, ref.features, matches, frame)
            rec["n_inliers"] = estimate.n_inliers
            if estimate.success and estimate.n_inliers < self.settings.min_inliers:
                estimate = MotionEstimate.failed(
                    f"{estimate.n_inliers} inliers < pipeline.min_inliers={self.settings.min_inliers}"
                )
            if estimate.success:
                m = matches.subset(estimate.inliers)
                correspondences = (
                    feats.points_cam[m.query_idx].astype(np.float64),
                    ref.features.points_cam[m.train_idx].astype(np.float64),
                )
            else:
                rec["feature_failure"] = estimate.reason

        if estimate is not None and estimate.success:
            T_init, rec["initial_guess"] = estimate.T_target_source, "features"
        elif self.settings.fallback == "constant_velocity":
            T_init, rec["initial_guess"] = self._velocity, "constant_velocity"
        else:
            T_init, rec["initial_guess"] = np.eye(4), "identity"
        if rec["initial_guess"] != "features" and self.features is not None:
            rec["fallback"] = rec["initial_guess"]

        T_rel: NDArray[np.float64] | None = None
        if self.registration is not None and prepared is not None and ref.prepared is not None:
            with timed("icp"):
                result: RegistrationResult = _call(
                    self.registration, "registration", "register", prepared, ref.prepared, T_init, correspondences
                )
            rec["icp"] = {
                "iterations": result.iterations,
                "fitness": round(float(result.fitness), 4),
                "rmse_m": None if not np.isfinite(result.rmse) else round(float(result.rmse), 5),
                "converged": bool(result.converged),
            }
            why = self._reject_icp(result, estimate)
            if why is None:
                T_rel, rec["method"] = result.T_target_source, "icp"
            else:
                rec["icp"]["rejected"] = why
        if T_rel is None and estimate is not None and estimate.success:
            T_rel, rec["method"] = estimate.T_target_source, "features"
        if T_rel is None:
            reasons = [r for r in (rec.get("feature_failure"), rec.get("icp", {}).get("rejected")) if r]
            return self._fail(frame, rec, timings, "; ".join(reasons) or "no estimator produced a pose")

        T_world_cam = ref.T_world_cam @ T_rel
        rec["status"] = "ok"
        rec["timings_ms"] = timings
        self._velocity = T_rel
        self._ref = _Reference(frame, feats, prepared, T_world_cam)
        return FrameResult(frame, T_world_cam, rec)

    def _reject_icp(self, result: RegistrationResult, estimate: MotionEstimate | None) -> str | None:
        s = self.settings
        if not result.success:
            return result.reason or "no usable result"
        if result.fitness < s.min_fitness:
            return f"fitness {result.fitness:.2f} < pipeline.min_fitness={s.min_fitness}"
        if result.rmse > s.max_rmse_m:
            return f"rmse {result.rmse * 100:.1f} cm > pipeline.max_rmse_m={s.max_rmse_m}"
        if estimate is not None and estimate.success:
            dev = float(np.linalg.norm(result.T_target_source[:3, 3] - estimate.T_target_source[:3, 3]))
            if dev > s.max_icp_deviation_m:
                return f"moved {dev * 100:.1f} cm from the feature estimate > pipeline.max_icp_deviation_m"
        return None

    def _fail(self, frame: RGBDFrame, rec: dict[str, Any], timings: dict[str, float], reason: str) -> FrameResult:
        rec.update(status="lost", reason=reason, timings_ms=timings)
        return FrameResult(frame, None, rec)


def _build(config: ResolvedConfig, section: str) -> Any:
    spec = config.stage(section)
    return None if spec is None else spec.build()
