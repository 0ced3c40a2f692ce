"""Registering a frame to a reference: the stateless service behind the tracker, the mapper's edge and loop
verification, relocalization and the calibration tools.

A frame is first *observed* (the sensor's depth model, the preprocessors, its features, its cloud prepared for
ICP), then *registered* to a reference (a keyframe, or another observation): features are matched and cleaned
by the estimator into an initial motion, which ICP refines; the pipeline's acceptance gates decide which of the
two, if any, stands. The answer is a frozen ``RegistrationOutcome``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import partial
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..contract.kinds import call_plugin
from ..contract.settings import PipelineSettings
from ..contract.stages import FeatureExtractor, Matcher, MotionEstimator, Preprocessor, Registration
from ..core.information import feature_information
from ..core.logs import in_run_context
from ..core.sensor import apply_depth_model
from ..core.types import Features, Matches, MotionEstimate, RegistrationResult, RGBDFrame
from .timing import StageTimer

__all__ = ["FrontendStages", "IcpReport", "Observation", "Preprocessed", "Reference", "Registrar", "RegistrationOutcome",
           "failure_reason"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
R = TypeVar("R")


@dataclass(frozen=True)
class FrontendStages:
    """The plugin instances a registrar runs (each registrar its own: the mapper's thread has its own)."""

    preprocessors: tuple[Preprocessor[Any], ...]
    features: FeatureExtractor[Any] | None
    matcher: Matcher[Any] | None
    estimator: MotionEstimator[Any] | None
    registration: Registration[Any, Any] | None

    @classmethod
    def build(cls, config: ResolvedConfig) -> FrontendStages:
        features = config.build("features", FeatureExtractor)
        return cls(
            tuple(config.build_all("preprocess", Preprocessor)),
            features,
            config.build("matcher", Matcher) if features else None,
            config.build("estimator", MotionEstimator) if features else None,
            config.build("registration", Registration),
        )


@dataclass(frozen=True)
class Preprocessed:
    """A frame with the sensor's depth model and the preprocessors applied (``Registrar.preprocess_ahead``), and the
    milliseconds they took."""

    frame: RGBDFrame
    ms: float


@dataclass(frozen=True, eq=False)
class Observation:
    """A frame ready to register: preprocessed, with its features (None: not extracted) and its cloud prepared by
    the registration stage (None: no registration stage, or no depth). ``valid_depth``: the share of pixels with a
    reading, to four decimals (0: treated as no depth)."""

    frame: RGBDFrame
    features: Features | None
    prepared: Any
    valid_depth: float


class Reference(Protocol):
    """What a frame is registered to: a keyframe, or another observation."""

    @property
    def features(self) -> Features | None: ...

    @property
    def prepared(self) -> Any: ...


@dataclass(frozen=True)
class IcpReport:
    """ICP's result as stats.json records it; ``rejected`` says why the gates refused it."""

    iterations: int
    fitness: float
    rmse_m: float | None
    converged: bool
    rejected: str | None = None

    def to_record(self) -> dict[str, Any]:
        rec: dict[str, Any] = {"iterations": self.iterations, "fitness": self.fitness, "rmse_m": self.rmse_m,
                               "converged": self.converged}
        if self.rejected is not None:
            rec["rejected"] = self.rejected
        return rec


@dataclass(frozen=True, eq=False)
class RegistrationOutcome:
    """A frame registered to a reference, or why not.

    ``T`` is T_ref_frame (None: no pose), with its ``information`` (``slamkit.core.information``) and its
    ``overlap`` (ICP fitness, or the feature inlier ratio); ``method`` says which estimate stands ("icp" or
    "features"). ``inliers`` are the feature inliers behind it (pixels in the frame, reference keypoint indices),
    None where there were none. The rest is what stats.json records of the attempt."""

    T: F64 | None
    information: F64 | None
    overlap: float
    method: str | None
    initial_guess: str
    fallback: str | None = None
    n_matches: int | None = None
    n_inliers: int | None = None
    feature_failure: str | None = None
    icp: IcpReport | None = None
    inliers: tuple[F32, NDArray[np.int64]] | None = None

    @property
    def success(self) -> bool:
        return self.T is not None

    @property
    def reason(self) -> str:
        """Why it produced no pose (feature and ICP reasons)."""
        return failure_reason(self.feature_failure, self.icp.rejected if self.icp is not None else None)

    def to_record(self) -> dict[str, Any]:
        rec: dict[str, Any] = {}
        if self.n_matches is not None:
            rec["n_matches"] = self.n_matches
        if self.n_inliers is not None:
            rec["n_inliers"] = self.n_inliers
        if self.feature_failure is not None:
            rec["feature_failure"] = self.feature_failure
        rec["initial_guess"] = self.initial_guess
        if self.fallback is not None:
            rec["fallback"] = self.fallback
        if self.icp is not None:
            rec["icp"] = self.icp.to_record()
        if self.method is not None:
            rec["method"] = self.method
        return rec


def failure_reason(feature_failure: str | None, icp_rejected: str | None) -> str:
    """Why registration attempts produced no pose, from the features' and ICP's reasons."""
    reasons = [r for r in (feature_failure, icp_rejected) if r]
    return "; ".join(reasons) or "no estimator produced a pose"


@dataclass(frozen=True, eq=False)
class _FeatureEstimate:
    """The feature stages' part of a registration."""

    estimate: MotionEstimate | None = None
    weak: MotionEstimate | None = None  # too few inliers to stand alone: at most a seed for ICP to confirm
    n_matches: int | None = None
    n_inliers: int | None = None  # the estimator's, before the pipeline's inlier minimum
    inliers: tuple[F32, NDArray[np.int64]] | None = None
    correspondences: tuple[F64, F64] | None = None

    @property
    def success(self) -> bool:
        return self.estimate is not None and self.estimate.success

    @property
    def failure(self) -> str | None:
        return None if self.estimate is None or self.estimate.success else self.estimate.reason


class Registrar:
    """Observes frames and registers them to references with a pipeline's stages and acceptance gates. It keeps
    no state between calls: the tracker, the mapper and the tools each hold one."""

    def __init__(self, stages: FrontendStages, settings: PipelineSettings) -> None:
        self.stages = stages
        self.settings = settings
        self._worker: ThreadPoolExecutor | None = None

    def _feature_worker(self) -> ThreadPoolExecutor:
        """The one thread that extracts features while the caller prepares the frame for ICP (started on first use,
        ended by ``close``)."""
        if self._worker is None:
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slamkit-features")
        return self._worker

    def close(self) -> None:
        """End the feature thread, if one was started (the registrar can be used again: it starts a new one)."""
        if self._worker is not None:
            self._worker.shutdown(wait=True)
            self._worker = None

    def __enter__(self) -> Registrar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @classmethod
    def from_config(cls, config: ResolvedConfig) -> Registrar:
        return cls(FrontendStages.build(config), config.pipeline)

    @property
    def features(self) -> FeatureExtractor[Any] | None:
        return self.stages.features

    @property
    def registration(self) -> Registration[Any, Any] | None:
        return self.stages.registration

    # -- observing a frame -------------------------------------------------------------------------------
    def preprocess(self, frame: RGBDFrame) -> RGBDFrame:
        """The sensor's own depth calibration (the camera's), then the configured preprocessors."""
        frame = apply_depth_model(frame)
        for p in self.stages.preprocessors:
            frame = call_plugin(p, "apply", frame)
        return frame

    def preprocess_ahead(self, frame: RGBDFrame) -> Preprocessed:
        """``preprocess``, timed, for ``observe`` to take later: another thread may do it ahead of the frame's turn
        (preprocessing depends on the frame alone)."""
        t0 = time.perf_counter()
        done = self.preprocess(frame)
        return Preprocessed(done, (time.perf_counter() - t0) * 1e3)

    def observe(
        self, frame: RGBDFrame | Preprocessed, velocity: F64 | None = None, timed: StageTimer | None = None,
        features: bool = True,
    ) -> Observation:
        """Preprocess a frame (unless it comes ``Preprocessed``), extract its features (unless ``features`` is False)
        and prepare it for ICP. ``velocity`` (the tracker's motion model) undoes the rolling shutter where the source
        gave none."""
        timed = timed or StageTimer()
        extract = partial(self.extract, timed=timed) if self.stages.features is not None and features else None
        done, prepared, feats, valid = self._observed(frame, velocity, timed, extract)
        return Observation(done, feats, prepared, valid)

    def observe_beside(
        self, frame: RGBDFrame | Preprocessed, velocity: F64 | None, timed: StageTimer, beside: Callable[[RGBDFrame], R]
    ) -> tuple[Observation, R | None]:
        """``observe`` without features, and ``beside`` of the preprocessed frame, run in the feature thread while
        the frame is prepared for ICP: a job that releases the GIL and reads nothing the preparation writes (the
        tracker's optical flow)."""
        done, prepared, out, valid = self._observed(frame, velocity, timed, beside)
        return Observation(done, None, prepared, valid), out

    def _observed(
        self, given: RGBDFrame | Preprocessed, velocity: F64 | None, timed: StageTimer,
        job: Callable[[RGBDFrame], R] | None,
    ) -> tuple[RGBDFrame, Any, R | None, float]:
        """The preprocessed frame, its prepared cloud, what ``job`` gave of it, and its share of valid depth."""
        if isinstance(given, Preprocessed):
            frame, timed.timings["preprocess"] = given.frame, given.ms
        else:
            with timed("preprocess"):
                frame = self.preprocess(given)
        if not self.settings.rolling_shutter:
            frame = replace(frame, velocity=None) if frame.velocity is not None else frame  # off means off
        elif frame.velocity is None and frame.camera.depth_readout_s:
            frame = replace(frame, velocity=velocity)  # a source's own (an IMU's) goes first
        n_valid = int(np.count_nonzero(frame.depth_m > 0))
        done, prepared, pending = None, None, None
        registration = self.stages.registration
        if job is not None:
            if registration is not None and n_valid:
                # OpenCV's feature extraction and optical flow release the GIL, so they run beside ICP preparation
                # (small-gicp holds the GIL: two small-gicp calls in two threads would take turns)
                pending = self._feature_worker().submit(in_run_context(job), frame)
            else:
                done = job(frame)
        if registration is not None and n_valid:
            with timed("icp_prepare"):
                prepared = call_plugin(registration, "prepare", frame)
        if pending is not None:
            done = pending.result()
        return frame, prepared, done, round(n_valid / frame.depth_m.size, 4)

    def extract(self, frame: RGBDFrame, timed: StageTimer | None = None) -> Features:
        assert self.stages.features is not None
        with (timed or StageTimer())("features"):
            feats: Features = call_plugin(self.stages.features, "extract", frame)
        return feats

    def with_features(self, obs: Observation, timed: StageTimer | None = None) -> Observation:
        """The observation with its own features, extracted now if it was observed without (flow tracking)."""
        if obs.features is not None or self.stages.features is None:
            return obs
        return replace(obs, features=self.extract(obs.frame, timed))

    # -- registering it ----------------------------------------------------------------------------------
    def register(
        self, obs: Observation, ref: Reference, guess: F64, timed: StageTimer | None = None,
        matches: Matches | None = None, min_inliers: int = 0,
    ) -> RegistrationOutcome:
        """``obs`` registered to ``ref``; ``guess`` (T_ref_frame) seeds ICP where the features give no estimate.
        ``matches`` between the observation's features and the reference's skip the matcher (flow tracks).
        ``min_inliers``: fewer feature inliers fail the registration before ICP (a loop closure's evidence)."""
        timed = timed or StageTimer()
        fe = self._feature_estimate(obs, ref, timed, matches)
        T_init, initial = self._initial_guess(obs, fe, guess)
        fallback = initial if initial not in ("features", "pose") and self.stages.features is not None else None
        common: dict[str, Any] = {"initial_guess": initial, "fallback": fallback, "n_matches": fe.n_matches,
                                  "n_inliers": fe.n_inliers, "feature_failure": fe.failure, "inliers": fe.inliers}
        if min_inliers and (fe.n_inliers or 0) < min_inliers:
            common["feature_failure"] = f"{fe.n_inliers or 0} inliers < {min_inliers} needed"
            return RegistrationOutcome(None, None, 0.0, None, **common)
        icp = None
        registration = self.stages.registration
        if registration is not None and obs.prepared is not None and ref.prepared is not None:
            with timed("icp"):
                result: RegistrationResult = call_plugin(registration, "register", obs.prepared, ref.prepared,
                                                         T_init, fe.correspondences)
            why = self._reject_icp(result, fe.estimate, obs.prepared, ref.prepared, fallback)
            icp = IcpReport(result.iterations, round(float(result.fitness), 4),
                            None if not np.isfinite(result.rmse) else round(float(result.rmse), 5),
                            bool(result.converged), why)
            if why is None:
                return RegistrationOutcome(result.T_target_source, result.information, float(result.fitness), "icp",
                                           icp=icp, **common)
        if fe.success:
            assert fe.estimate is not None
            return RegistrationOutcome(fe.estimate.T_target_source, feature_information(fe.estimate),
                                       fe.estimate.confidence, "features", icp=icp, **common)
        return RegistrationOutcome(None, None, 0.0, None, icp=icp, **common)

    def _feature_estimate(
        self, obs: Observation, ref: Reference, timed: StageTimer, matches: Matches | None
    ) -> _FeatureEstimate:
        feats, ref_feats = obs.features, ref.features
        if feats is None or ref_feats is None:
            return _FeatureEstimate()
        matcher, estimator = self.stages.matcher, self.stages.estimator
        assert matcher is not None and estimator is not None
        if matches is None:
            with timed("matching"):
                matches = call_plugin(matcher, "match", feats, ref_feats)
        with timed("estimation"):
            estimate: MotionEstimate = call_plugin(estimator, "estimate", feats, ref_feats, matches, obs.frame)
        weak, n_inliers, minimum = None, estimate.n_inliers, self.settings.min_inliers
        if estimate.success and n_inliers < minimum:
            weak, estimate = estimate, MotionEstimate.failed(f"{n_inliers} inliers < pipeline.min_inliers={minimum}")
        if not estimate.success:
            return _FeatureEstimate(estimate, weak, len(matches), n_inliers)
        m = matches.subset(estimate.inliers)
        pairs = (feats.points_cam[m.query_idx].astype(np.float64), ref_feats.points_cam[m.train_idx].astype(np.float64))
        return _FeatureEstimate(estimate, None, len(matches), n_inliers, (feats.keypoints_px[m.query_idx], m.train_idx), pairs)

    def _initial_guess(self, obs: Observation, fe: _FeatureEstimate, guess: F64) -> tuple[F64, str]:
        """ICP's starting pose, and where it came from."""
        s = self.settings
        if fe.success:
            assert fe.estimate is not None
            return fe.estimate.T_target_source, "features"
        if obs.features is None and self.stages.features is not None:  # registered by ICP alone: the caller's guess
            return guess, "pose"
        if fe.weak is not None and self.stages.registration is not None and s.fallback_must_converge:
            return fe.weak.T_target_source, "weak_features"  # counts only if ICP converges
        if s.fallback == "constant_velocity":
            return guess, "constant_velocity"
        return np.eye(4), "identity"

    def _reject_icp(
        self, result: RegistrationResult, estimate: MotionEstimate | None, source: Any, target: Any,
        fallback: str | None,
    ) -> str | None:
        """Why ICP's result must not stand (None: it stands)."""
        s = self.settings
        if not result.success:
            return result.reason or "no usable result"
        if fallback and s.fallback_must_converge and not result.converged:
            # no feature estimate to compare with: an ICP that stopped short of convergence from a motion-model
            # guess is no evidence of the pose
            return (f"ICP from the {fallback} guess did not converge in {result.iterations} iterations "
                    "(pipeline.fallback_must_converge)")
        if result.fitness < s.min_fitness:
            return f"fitness {result.fitness:.2f} < pipeline.min_fitness={s.min_fitness}"
        if result.rmse > s.max_rmse_m:
            return f"rmse {result.rmse * 100:.1f} cm > pipeline.max_rmse_m={s.max_rmse_m}"
        if estimate is not None and estimate.success:
            dev = float(np.linalg.norm(result.T_target_source[:3, 3] - estimate.T_target_source[:3, 3]))
            if dev > s.max_icp_deviation_m:
                # they disagree: keep whichever explains the depth better (same dense evidence for both)
                assert self.stages.registration is not None
                alt = self.stages.registration.evaluate(source, target, estimate.T_target_source)
                if alt is None or (alt.success and alt.rmse < result.rmse and alt.fitness >= result.fitness - 0.02):
                    return (f"moved {dev * 100:.1f} cm from the feature estimate (> pipeline.max_icp_deviation_m) "
                            "and fits the depth no better")
        return None
