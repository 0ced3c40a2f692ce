"""RGB-D odometry against keyframes, composed from the configured stage plugins.

For each frame: preprocess -> features -> match against the current keyframe -> outlier rejection and
initial motion -> ICP refinement seeded with it -> chain the relative pose onto the keyframe's pose.
Between keyframes, optical-flow tracks of the keyframe's keypoints (``slamkit.flow``) stand in for features
and matching.
A frame that cannot be registered keeps no pose (it is reported, never invented); the next frame is again
registered against the keyframe. The keyframe policy decides when a tracked frame becomes the keyframe.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .config import ResolvedConfig
from .errors import PluginError, SlamkitError
from .flow import FlowTracker
from .geometry import apply_depth_model, se3_inverse
from .stages import FeatureExtractor, KeyframePolicy, Matcher, MotionEstimator, Preprocessor, Registration
from .types import Features, Matches, MotionEstimate, RegistrationResult, RGBDFrame

__all__ = ["FrameResult", "Keyframe", "Odometry", "Registered", "StageTimer", "failure_reason"]


@dataclass
class Keyframe:
    """A frame later frames register to; ``T_prev_kf`` and ``information`` describe its odometry edge to
    keyframe ``ref_id`` (the previous keyframe, or the earlier one tracking was re-localized against)."""

    kf_id: int
    frame: RGBDFrame
    features: Features | None
    prepared: Any
    T_world_kf: NDArray[np.float64]
    T_prev_kf: NDArray[np.float64] | None = None
    information: NDArray[np.float64] | None = None
    ref_id: int | None = None
    #: tracking restarts after it stays lost: each restart begins a segment, whose first keyframe's edge to
    #: ``ref_id`` is no measurement (``information`` is None) but where tracking was lost
    segment: int = 0


class Registered(NamedTuple):
    """A frame registered to a reference keyframe: the relative pose T_ref_frame, its information matrix, the
    overlap (ICP fitness or feature confidence), and the feature inliers behind it (pixels in the frame,
    reference keypoint indices), None where the pose came from ICP alone."""

    T: NDArray[np.float64]
    information: NDArray[np.float64]
    overlap: float
    inliers: tuple[NDArray[np.float32], NDArray[np.int64]] | None = None


@dataclass
class FrameResult:
    """What the odometry decided for one frame; ``record`` is its row in ``stats.json``.

    ``T_world_cam`` is the odometry (chained) pose, None when the frame is lost; ``kf_id`` and ``T_kf_cur``
    anchor the frame to its keyframe, so its pose follows when the backend moves the keyframe. After tracking
    returns to an earlier keyframe, ``T_world_cam`` still continues the chain of relative motions (the raw
    odometry), while keyframe poses stay consistent with the keyframe tracking returned to.
    """

    frame: RGBDFrame
    T_world_cam: NDArray[np.float64] | None
    record: dict[str, Any] = field(default_factory=dict)
    kf_id: int | None = None
    T_kf_cur: NDArray[np.float64] | None = None
    new_keyframe: Keyframe | None = None
    #: tracking moved on to an earlier keyframe it came back to: (from kf, to kf, T_from_to, information)
    revisit: tuple[int, int, NDArray[np.float64], NDArray[np.float64]] | None = None

    @property
    def tracked(self) -> bool:
        return self.T_world_cam is not None


class StageTimer:
    """``with timer("icp"): ...`` adds the block's milliseconds to ``timings["icp"]``."""

    def __init__(self, timings: dict[str, float] | None = None) -> None:
        self.timings = {} if timings is None else timings

    def __call__(self, stage: str) -> _Stage:
        return _Stage(self.timings, stage)


def failure_reason(rec: dict[str, Any]) -> str:
    """Why a registration attempt recorded in ``rec`` produced no pose (feature and ICP reasons)."""
    reasons = [r for r in (rec.get("feature_failure"), rec.get("icp", {}).get("rejected")) if r]
    return "; ".join(reasons) or "no estimator produced a pose"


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
    """Stateful tracker. Feed frames in time order to :meth:`process`.

    Each frame is registered to the current keyframe (so drift grows per keyframe, not per frame), with flow
    tracks of the keyframe's keypoints as correspondences while they last; the
    keyframe policy decides when the frame becomes the new keyframe. Before a new one is made, the frame is
    registered to the nearest earlier keyframes (``keyframe_finder``, the mapper's): when one is close enough
    that the policy would keep it, tracking returns to it and no keyframe is added, so a camera that comes
    back to a place reuses its keyframes (no drift is added there, and the keyframe count grows with the
    explored space, not with time). Every new keyframe is reported with its relative pose to the previous
    keyframe and the registration's information matrix, for the backend.
    """

    def __init__(self, config: ResolvedConfig) -> None:
        self.settings = config.pipeline
        self.preprocessors: list[Preprocessor] = [s.build() for s in config.stage_list("preprocess")]  # type: ignore[misc]
        self.features: FeatureExtractor | None = _build(config, "features")
        self.matcher: Matcher | None = _build(config, "matcher") if self.features else None
        self.estimator: MotionEstimator | None = _build(config, "estimator") if self.features else None
        self.registration: Registration | None = _build(config, "registration")
        self.policy: KeyframePolicy = _build(config, "keyframes")
        self.keyframe: Keyframe | None = None
        self._n_keyframes = 0
        self._T_kf_last = np.eye(4)  # pose of the last tracked frame in the keyframe
        self._velocity = np.eye(4)  # last relative motion between consecutive tracked frames
        self._velocity_dt: float | None = None  # the seconds it took (None: no motion model)
        self._t_last = 0.0  # time of the last tracked frame
        self._kf_since = 0.0  # when tracking started on the current keyframe
        self._T_odom_map = np.eye(4)  # raw odometry chain <- keyframe world (they part when tracking returns)
        self._lost_in_row = 0
        self._n_segments = 1
        #: called when a frame cannot be registered to the current keyframe: (frame, features, prepared, record)
        #: -> (earlier keyframe, the frame registered to it) or None; the mapper provides it
        self.relocalizer: Callable[..., tuple[Keyframe, Registered] | None] | None = None
        #: follows the keyframe's keypoints between keyframes (pipeline.flow_tracking) instead of matching
        self.flow = FlowTracker(self.settings.flow_min_tracks) if self.settings.flow_tracking and self.features else None
        #: (T_world_cam, segment) -> earlier keyframes of that segment nearest to that pose, nearest first; the
        #: mapper provides it
        self.keyframe_finder: Callable[[NDArray[np.float64], int], list[Keyframe]] | None = None

    # -- one frame ---------------------------------------------------------------------------------------
    def process(self, frame: RGBDFrame) -> FrameResult:
        timings: dict[str, float] = {}
        timed = StageTimer(timings)
        rec: dict[str, Any] = {"index": frame.index, "timestamp": frame.timestamp}
        kf = self.keyframe
        follow = self.flow is not None and kf is not None and self.flow.following(kf.kf_id)
        frame, feats, prepared = self.observe(frame, rec, timed, features=not follow)  # flow: features on demand

        if kf is None:
            if not rec["valid_depth"]:
                return self._fail(frame, rec, timings, "no valid depth in the first frame")
            new = self._make_keyframe(frame, feats, prepared, np.eye(4))
            self._t_last = frame.timestamp
            rec.update(status="ok", method="first_frame", keyframe=new.kf_id, new_keyframe=True)
            rec["timings_ms"] = timings
            return FrameResult(frame, np.eye(4), rec, kf_id=new.kf_id, T_kf_cur=np.eye(4), new_keyframe=new)
        if not rec["valid_depth"]:
            self._seed_flow(kf, frame, None)  # the tracks end here
            return self._fail(frame, rec, timings, "no valid depth")

        guess = self._T_kf_last @ self._velocity
        outcome = None
        if follow:
            assert self.flow is not None and kf.features is not None
            with timed("flow"):
                tracked = self.flow.track(frame, kf.features)
            if tracked is not None:
                rec["n_tracked"] = len(tracked[1])
                outcome = self.register(frame, tracked[0], prepared, kf, guess, rec, timed, matches=tracked[1])
            if outcome is not None and outcome.inliers is not None:
                self.flow.keep_only(outcome.inliers[1])
            else:  # too few tracks, or no motion estimate from them: match features as usual
                rec["flow"], outcome = "fallback", None
                feats = self._features(frame, feats, rec, timed)
        if outcome is None:
            outcome = self.register(frame, feats, prepared, kf, guess, rec, timed)
            self._seed_flow(kf, frame, outcome)
        if outcome is None and self.relocalizer is not None:
            lost_reason = failure_reason(rec)
            with timed("relocalization"):
                found = self.relocalizer(frame, feats, prepared, rec)
            if found is not None:  # view returned to an earlier keyframe: track from there
                kf, outcome = found
                self._switch(kf, outcome.T, frame.timestamp)
                self._velocity, self._velocity_dt = np.eye(4), None
                outcome = outcome._replace(overlap=0.0)
                rec["lost_reason"] = lost_reason
                self._seed_flow(kf, frame, outcome)
        if outcome is None:
            n = self.settings.new_segment_after
            if n and self._lost_in_row >= n and feats is not None and len(feats) >= self.settings.min_inliers:
                return self._new_segment(frame, feats, prepared, rec, timings, kf)
            return self._fail(frame, rec, timings, failure_reason(rec))
        self._lost_in_row = 0
        T_kf_cur, information, overlap, _ = outcome
        T_map_cam = kf.T_world_kf @ T_kf_cur
        self._velocity = se3_inverse(self._T_kf_last) @ T_kf_cur
        self._velocity_dt, self._t_last = frame.timestamp - self._t_last, frame.timestamp
        self._T_kf_last = T_kf_cur
        rec.update(status="ok", keyframe=kf.kf_id, segment=kf.segment)
        result = FrameResult(frame, self._T_odom_map @ T_map_cam, rec, kf_id=kf.kf_id, T_kf_cur=T_kf_cur)
        if self.policy.is_keyframe(T_kf_cur, frame.timestamp - self._kf_since, overlap):
            if self.registration is None:  # without ICP a return is verified by features
                feats = self._features(frame, feats, rec, timed)
            with timed("revisit"):  # a frame followed by flow has no features: ICP alone, from its pose
                back = self._revisit(frame, feats, prepared, kf, T_map_cam, rec)
            if back is not None:
                old, there = back
                T_old_cur = there.T
                result.revisit = (kf.kf_id, old.kf_id, T_kf_cur @ se3_inverse(T_old_cur),
                                  _chained_information(information, there.information))
                # the raw chain goes on from this frame's chained pose; the keyframe world follows ``old``
                self._T_odom_map = result.T_world_cam @ se3_inverse(old.T_world_kf @ T_old_cur)  # type: ignore[operator]
                self._switch(old, T_old_cur, frame.timestamp)
                self._seed_flow(old, frame, there)
                rec["keyframe"] = old.kf_id
                result.kf_id, result.T_kf_cur = old.kf_id, T_old_cur
            else:
                feats = self._features(frame, feats, rec, timed)  # a new keyframe needs its own
                new = self._make_keyframe(frame, feats, prepared, T_map_cam)
                new.T_prev_kf, new.information, new.ref_id = T_kf_cur, information, kf.kf_id
                rec["new_keyframe"] = True
                result.new_keyframe = new
                result.kf_id, result.T_kf_cur = new.kf_id, np.eye(4)
        rec["timings_ms"] = timings
        return result

    def _new_segment(
        self, frame: RGBDFrame, feats: Features, prepared: Any, rec: dict[str, Any], timings: dict[str, float], kf: Keyframe
    ) -> FrameResult:
        """Restart tracking at this frame: a keyframe of a new segment, placed where tracking was lost (its
        relation to the map is unknown until the mapper joins the segments by a verified edge)."""
        lost = self._lost_in_row
        T_map = kf.T_world_kf @ self._T_kf_last  # the last tracked pose
        new = self._make_keyframe(frame, feats, prepared, T_map, segment=self._n_segments)
        self._n_segments += 1
        new.T_prev_kf, new.ref_id = self._T_kf_last, kf.kf_id
        self._velocity, self._velocity_dt = np.eye(4), None
        self._t_last = frame.timestamp
        self._lost_in_row = 0
        rec.update(status="ok", method="new_segment", keyframe=new.kf_id, segment=new.segment, new_keyframe=True,
                   lost_reason=failure_reason(rec), note=f"tracking restarted after {lost} lost frames: segment "
                   f"{new.segment} starts here, placed where tracking was lost until an edge joins it to the map")
        rec["timings_ms"] = timings
        return FrameResult(frame, self._T_odom_map @ T_map, rec, kf_id=new.kf_id, T_kf_cur=np.eye(4), new_keyframe=new)

    # -- flow tracking between keyframes -----------------------------------------------------------------
    def _features(self, frame: RGBDFrame, feats: Features | None, rec: dict[str, Any], timed: StageTimer) -> Features | None:
        """This frame's own features, extracted now if the frame was followed by flow."""
        if feats is None and self.features is not None:
            feats = self._extract(frame, timed)
            rec["n_keypoints"] = len(feats)
        return feats

    def _seed_flow(self, kf: Keyframe, frame: RGBDFrame, registered: Registered | None) -> None:
        """Follow ``kf`` from this frame, as registered to it (None: not registered, the tracks end): from the
        feature inliers of that registration, or (too few of them, or a registration by ICP alone) where its
        keypoints project at the registered pose: blur or little texture can leave few matches while most
        keypoints are still in view."""
        if self.flow is None:
            return
        if registered is not None and registered.inliers is not None and len(registered.inliers[1]) >= self.flow.min_tracks:
            self.flow.seed(kf.kf_id, frame, *registered.inliers)
        elif registered is not None and kf.features is not None:
            self.flow.seed_projected(kf.kf_id, frame, kf.features, registered.T)
        else:
            self.flow.stop()

    def _revisit(
        self, frame: RGBDFrame, feats: Features | None, prepared: Any, current: Keyframe, T_map_cam: NDArray[np.float64],
        rec: dict[str, Any], n_candidates: int = 2,
    ) -> tuple[Keyframe, Registered] | None:
        """An earlier keyframe this frame is close enough to for the policy to keep tracking against it, and
        the frame's registration to it, seeded with the current pose estimate.

        The ``n_candidates`` nearest keyframes by that estimate are tried even where it puts them beyond the
        policy's thresholds: the estimate has drifted by as much as the return would correct, and only the
        registration tells (on fr1_rpy at every third frame, ruling them out by the estimate cost 6.47
        against 2.87 cm ATE)."""
        if self.keyframe_finder is None:
            return None
        candidates = [other for other in self.keyframe_finder(T_map_cam, current.segment) if other.kf_id != current.kf_id]
        for other in candidates[:n_candidates]:
            guess = se3_inverse(other.T_world_kf) @ T_map_cam
            r: dict[str, Any] = {}
            out = self.register(frame, feats, prepared, other, guess, r)
            if out is None or (self.registration is not None and r.get("method") != "icp"):
                continue  # dense confirmation is required where a registration stage exists
            if not self.policy.is_keyframe(out.T, 0.0, out.overlap):
                rec["revisited"] = other.kf_id
                return other, out
        return None

    def preprocess(self, frame: RGBDFrame) -> RGBDFrame:
        """The sensor's own depth calibration (the camera's), then the configured preprocessors."""
        frame = apply_depth_model(frame)
        for p in self.preprocessors:
            frame = _call(p, "preprocessor", "apply", frame)
        return frame

    def observe(
        self, frame: RGBDFrame, rec: dict[str, Any], timed: StageTimer | None = None, features: bool = True
    ) -> tuple[RGBDFrame, Features | None, Any]:
        """Preprocess a frame, extract its features (unless ``features`` is False) and prepare it for ICP."""
        timed = timed or StageTimer()
        with timed("preprocess"):
            frame = self.preprocess(frame)
        if not self.settings.rolling_shutter:
            frame = replace(frame, velocity=None) if frame.velocity is not None else frame  # off means off
        elif frame.velocity is None and frame.camera.depth_readout_s:
            frame = replace(frame, velocity=self.velocity())  # a source's own (an IMU's) goes first
        if frame.velocity is not None and frame.camera.depth_readout_s:  # the motion the depth was deskewed by
            rec["deskew_deg_s"] = round(float(np.degrees(np.linalg.norm(frame.velocity[:3]))), 1)
            rec["deskew_m_s"] = round(float(np.linalg.norm(frame.velocity[3:6])), 3)
        n_valid = int(np.count_nonzero(frame.depth_m > 0))
        rec["valid_depth"] = round(n_valid / frame.depth_m.size, 4)
        feats, prepared = None, None
        pending = None
        if self.features is not None and features:
            if self.registration is not None and n_valid:
                # OpenCV's feature extraction releases the GIL, so it runs beside ICP preparation (small-gicp
                # holds the GIL: two small-gicp calls in two threads would take turns)
                pending = _feature_worker().submit(self._extract, frame, timed)
            else:
                feats = self._extract(frame, timed)
        if self.registration is not None and n_valid:
            with timed("icp_prepare"):
                prepared = _call(self.registration, "registration", "prepare", frame)
        if pending is not None:
            feats = pending.result()
        if feats is not None:
            rec["n_keypoints"] = len(feats)
        return frame, feats, prepared

    def _extract(self, frame: RGBDFrame, timed: StageTimer) -> Features:
        with timed("features"):
            feats: Features = _call(self.features, "features", "extract", frame)
        return feats

    def register(
        self,
        frame: RGBDFrame,
        feats: Features | None,
        prepared: Any,
        ref: Keyframe,
        guess: NDArray[np.float64],
        rec: dict[str, Any],
        timed: StageTimer | None = None,
        matches: Matches | None = None,
    ) -> Registered | None:
        """The frame registered to ``ref``, or None; details go into ``rec``. ``matches`` between ``feats`` and
        the reference's features skip the matcher (flow tracks)."""
        timed = timed or StageTimer()
        estimate: MotionEstimate | None = None
        weak: MotionEstimate | None = None  # too few inliers to stand alone: at most a seed for ICP to confirm
        correspondences = None
        inliers = None
        if feats is not None and ref.features is not None:
            assert self.matcher is not None and self.estimator is not None
            if matches is None:
                with timed("matching"):
                    matches = _call(self.matcher, "matcher", "match", feats, ref.features)
            rec["n_matches"] = len(matches)
            with timed("estimation"):
                estimate = _call(self.estimator, "estimator", "estimate", feats, ref.features, matches, frame)
            rec["n_inliers"] = estimate.n_inliers
            if estimate.success and estimate.n_inliers < self.settings.min_inliers:
                weak, estimate = estimate, MotionEstimate.failed(
                    f"{estimate.n_inliers} inliers < pipeline.min_inliers={self.settings.min_inliers}"
                )
            if estimate.success:
                m = matches.subset(estimate.inliers)
                inliers = (feats.keypoints_px[m.query_idx], m.train_idx)
                correspondences = (
                    feats.points_cam[m.query_idx].astype(np.float64),
                    ref.features.points_cam[m.train_idx].astype(np.float64),
                )
            else:
                rec["feature_failure"] = estimate.reason

        if estimate is not None and estimate.success:
            T_init, rec["initial_guess"] = estimate.T_target_source, "features"
        elif feats is None and self.features is not None:  # registered by ICP alone: the caller's pose guess
            T_init, rec["initial_guess"] = guess, "pose"
        elif weak is not None and self.registration is not None and self.settings.fallback_must_converge:
            T_init, rec["initial_guess"] = weak.T_target_source, "weak_features"  # counts only if ICP converges
        elif self.settings.fallback == "constant_velocity":
            T_init, rec["initial_guess"] = guess, "constant_velocity"
        else:
            T_init, rec["initial_guess"] = np.eye(4), "identity"
        if rec["initial_guess"] not in ("features", "pose") and self.features is not None:
            rec["fallback"] = rec["initial_guess"]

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
            why = self._reject_icp(result, estimate, prepared, ref.prepared, rec.get("fallback"))
            if why is None:
                rec["method"] = "icp"
                return Registered(result.T_target_source, result.information, float(result.fitness), inliers)
            rec["icp"]["rejected"] = why
        if estimate is not None and estimate.success:
            rec["method"] = "features"
            return Registered(estimate.T_target_source, _feature_information(estimate), estimate.confidence, inliers)
        return None

    # -- helpers -----------------------------------------------------------------------------------------
    def velocity(self) -> NDArray[np.float64] | None:
        """The camera's body velocity (angular rad/s, linear m/s) by the motion model: the last relative motion
        between consecutive tracked frames over the time it took; None before there is one."""
        dt = self._velocity_dt
        if dt is None or not dt > 0:
            return None
        V = self._velocity
        return np.concatenate([Rotation.from_matrix(V[:3, :3]).as_rotvec(), V[:3, 3]]) / dt

    def _make_keyframe(
        self, frame: RGBDFrame, feats: Features | None, prepared: Any, T_world: NDArray[np.float64], segment: int | None = None
    ) -> Keyframe:
        """A new keyframe, in the current keyframe's segment unless ``segment`` is given."""
        if segment is None:
            segment = self.keyframe.segment if self.keyframe is not None else 0
        kf = Keyframe(self._n_keyframes, frame, feats, prepared, T_world, segment=segment)
        self._n_keyframes += 1
        if self.flow is not None and feats is not None:
            ok = np.flatnonzero(feats.has_depth)
            self.flow.seed(kf.kf_id, frame, feats.keypoints_px[ok], ok)
        self._switch(kf, np.eye(4), frame.timestamp)
        return kf

    def _switch(self, kf: Keyframe, T_kf_cur: NDArray[np.float64], stamp: float) -> None:
        self.keyframe, self._T_kf_last, self._kf_since = kf, T_kf_cur, stamp

    def _reject_icp(
        self, result: RegistrationResult, estimate: MotionEstimate | None, source: Any, target: Any,
        fallback: str | None = None,
    ) -> str | None:
        s = self.settings
        if not result.success:
            return result.reason or "no usable result"
        if fallback and s.fallback_must_converge and not result.converged:
            # no feature estimate to compare with: an ICP that stopped short of convergence from a motion-model
            # guess is no evidence of the pose (on fr1_rpy at every 3rd frame, one such frame, accepted, became a
            # keyframe 35 cm off)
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
                assert self.registration is not None
                alt = self.registration.evaluate(source, target, estimate.T_target_source)
                if alt is None or (alt.success and alt.rmse < result.rmse and alt.fitness >= result.fitness - 0.02):
                    return (f"moved {dev * 100:.1f} cm from the feature estimate (> pipeline.max_icp_deviation_m) "
                            "and fits the depth no better")
        return None

    def _fail(self, frame: RGBDFrame, rec: dict[str, Any], timings: dict[str, float], reason: str) -> FrameResult:
        self._lost_in_row += 1
        rec.update(status="lost", reason=reason, timings_ms=timings)
        return FrameResult(frame, None, rec)


@functools.cache
def _feature_worker() -> ThreadPoolExecutor:
    """The one thread that extracts features while the caller prepares the frame for ICP."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="slamkit-features")


def _chained_information(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Information of a relative pose composed from two registrations: their covariances add (first order,
    frames' adjoints neglected: the two registrations share the frame, and are taken at small offsets)."""
    cov = np.linalg.pinv(a, hermitian=True) + np.linalg.pinv(b, hermitian=True)
    return np.asarray(np.linalg.pinv(0.5 * (cov + cov.T), hermitian=True))


def _feature_information(estimate: MotionEstimate) -> NDArray[np.float64]:
    """Information of a feature-only estimate: isotropic, from its inlier count and residual."""
    sigma_t = max(float(estimate.rmse) if np.isfinite(estimate.rmse) else 0.01, 0.003) / np.sqrt(max(estimate.n_inliers, 1))
    sigma_r = sigma_t / 1.5  # about the scene depth, in radians per metre of lever
    return np.diag([sigma_r**-2] * 3 + [sigma_t**-2] * 3)


def _build(config: ResolvedConfig, section: str) -> Any:
    spec = config.stage(section)
    return None if spec is None else spec.build()
