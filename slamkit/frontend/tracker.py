"""The tracking state machine: each frame registered to the current keyframe, new keyframes, returns to earlier
ones, relocalization when lost, and new segments when tracking stays lost.

For each frame: observe (depth model, preprocessors, features, ICP preparation) -> register to the current
keyframe (features matched, or the keyframe's keypoints followed by optical flow, then ICP) -> chain the
relative pose onto the keyframe's pose. A frame that cannot be registered keeps no pose (it is reported, never
invented); the next frame is again registered against the keyframe. The keyframe policy decides when a tracked
frame becomes the keyframe.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..contract.config import ResolvedConfig
from ..contract.kinds import call_plugin
from ..contract.settings import MappingSettings, PipelineSettings
from ..contract.stages import KeyframePolicy
from ..core.geometry import se3_inverse
from ..core.information import chained_information
from ..core.types import RGBDFrame, UnreadableFrame
from .flow import FlowTracker, Followed
from .keyframe import Edge, Keyframe, KeyframeIds, KeyframeIndex
from .record import FrameRecord
from .registrar import Observation, Preprocessed, Registrar, RegistrationOutcome
from .timing import StageTimer

__all__ = ["FrameResult", "Tracker"]

logger = logging.getLogger(__name__)

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass
class FrameResult:
    """What the tracker decided for one frame; ``record`` is its row in ``stats.json``.

    ``T_world_cam`` is the odometry (chained) pose, None when the frame is lost; ``kf_id`` and ``T_kf_cur``
    anchor the frame to its keyframe, so its pose follows when the backend moves the keyframe. After tracking
    returns to an earlier keyframe, ``T_world_cam`` still continues the chain of relative motions (the raw
    odometry), while keyframe poses stay consistent with the keyframe tracking returned to. ``frame`` is the
    frame as observed (preprocessed).
    """

    frame: RGBDFrame
    T_world_cam: F64 | None
    record: FrameRecord
    kf_id: int | None = None
    T_kf_cur: F64 | None = None
    new_keyframe: Keyframe | None = None
    #: tracking moved on to an earlier keyframe it came back to: the edge from the one it left
    revisit: Edge | None = None
    #: the frame's keypoints (pixels) where it has its own, and the feature inliers its pose rests on
    keypoints: F32 | None = None
    inliers: F32 | None = None
    #: the frame as the source gave it (before the depth model and the preprocessors), where the run keeps it
    source_frame: RGBDFrame | None = None

    @property
    def tracked(self) -> bool:
        return self.T_world_cam is not None


def body_velocity(motion: F64, dt: float | None) -> F64 | None:
    """A relative motion ``motion`` (4x4) over ``dt`` seconds as a body velocity (angular rad/s, linear m/s); None
    without a positive ``dt``."""
    if dt is None or not dt > 0:
        return None
    out: F64 = np.concatenate([Rotation.from_matrix(motion[:3, :3]).as_rotvec(), motion[:3, 3]]) / dt
    return out


class Tracker:
    """Stateful tracker. Feed frames in time order to ``process``.

    Each frame is registered to the current keyframe (so drift grows per keyframe, not per frame), with flow
    tracks of the keyframe's keypoints as correspondences while they last. Before a new keyframe is made, the
    frame is registered to the nearest earlier keyframes of ``index``: when one is close enough that the policy
    would keep it, tracking returns to it and no keyframe is added, so the keyframe count grows with the explored
    space, not with time. A lost frame is registered to the keyframes of ``index`` that look most alike
    (relocalization). Without an index, neither happens.

    New keyframes and segments take their ids from ``ids`` (a saved map's continued, or a map other trackers
    share). Where the index holds keyframes at the first frame (a saved map, another robot's), the first frame is
    relocalized in them; where it cannot be, the session is a segment of its own until a loop closure joins it.
    """

    def __init__(self, registrar: Registrar, policy: KeyframePolicy[Any], pipeline: PipelineSettings,
                 mapping: MappingSettings, index: KeyframeIndex | None = None, ids: KeyframeIds | None = None) -> None:
        self.registrar, self.policy, self.settings, self.mapping, self.index = registrar, policy, pipeline, mapping, index
        self.keyframe: Keyframe | None = None
        #: the first frame found keyframes in the index to relocalize in
        self.in_map = False
        self.ids = ids if ids is not None else KeyframeIds()
        self._first_segment = self.ids.segment()
        self._T_kf_last = np.eye(4)  # pose of the last tracked frame in the keyframe
        self._velocity = np.eye(4)  # last relative motion between consecutive tracked frames
        self._velocity_dt: float | None = None  # the seconds it took (None: no motion model)
        self._t_last = 0.0  # time of the last tracked frame
        self._kf_since = 0.0  # when tracking started on the current keyframe
        self._T_odom_map = np.eye(4)  # raw odometry chain <- keyframe world (they part when tracking returns)
        self._lost_in_row = 0
        #: follows the keyframe's keypoints between keyframes (pipeline.flow_tracking) instead of matching
        use_flow = pipeline.flow_tracking and registrar.features is not None
        self.flow = FlowTracker(pipeline.flow_min_tracks, max_tracks=pipeline.flow_max_tracks) if use_flow else None

    @classmethod
    def from_config(cls, config: ResolvedConfig, index: KeyframeIndex | None = None,
                    ids: KeyframeIds | None = None) -> Tracker:
        """A tracker with its own stages (a registrar and the keyframe policy) from a resolved config."""
        policy = config.build("keyframes", KeyframePolicy)
        assert policy is not None  # a required kind
        return cls(Registrar.from_config(config), policy, config.pipeline, config.mapping, index, ids)

    def close(self) -> None:
        """End the threads the tracker's registrar started."""
        self.registrar.close()

    # -- one frame ---------------------------------------------------------------------------------------
    def process(self, frame: RGBDFrame, ahead: Preprocessed | None = None) -> FrameResult:
        """Track ``frame``; ``ahead``: that frame preprocessed already (``Registrar.preprocess_ahead``)."""
        rec = FrameRecord(frame.index, frame.timestamp)
        timed = StageTimer(rec.timings_ms)
        kf = self.keyframe
        followed: Followed | None = None
        if self.flow is not None and kf is not None and self.flow.following(kf.kf_id):  # features on demand
            follow = partial(self.flow.follow, timed=timed)
            obs, followed = self.registrar.observe_beside(ahead or frame, self.velocity(), timed, follow)
        else:
            obs = self.registrar.observe(ahead or frame, self.velocity(), timed)
        rec.observed(obs)
        if kf is None:
            return self._first(obs, rec, timed)
        if not obs.valid_depth:
            self._seed_flow(kf, obs.frame, None)  # the tracks end here
            return self._fail(obs.frame, rec, "no valid depth")
        obs, outcome = self._register_to_keyframe(obs, kf, followed, rec, timed)
        if outcome is None:
            found = self._relocalize(obs, rec, timed)
            if found is not None:
                kf, outcome = found
        if outcome is None:
            n, feats = self.settings.new_segment_after, obs.features
            if n and self._lost_in_row >= n and feats is not None and len(feats) >= self.settings.min_inliers:
                return self._new_segment(obs, rec, kf)
            return self._fail(obs.frame, rec, rec.failure_reason())
        return self._tracked(obs, kf, outcome, rec, timed)

    def skip(self, frame: UnreadableFrame) -> FrameRecord:
        """A frame the source could not read: it is lost (it counts towards a new segment), and the flow tracks end,
        since the images between are missing. Its record for stats.json."""
        self._lost_in_row += 1
        if self.flow is not None:
            self.flow.stop()
        return FrameRecord(frame.index, frame.timestamp, reason=frame.reason, unreadable=True)

    def _first(self, obs: Observation, rec: FrameRecord, timed: StageTimer) -> FrameResult:
        if not obs.valid_depth:
            return self._fail(obs.frame, rec, "no valid depth in the first frame")
        self._t_last = obs.frame.timestamp
        self.in_map = self.index is not None and len(self.index) > 0
        if self.in_map:
            found = self._relocalize(obs, rec, timed)
            if found is not None:  # in the map's frame from here on
                return self._tracked(obs, *found, rec, timed)
        new = self._make_keyframe(obs, np.eye(4), segment=self._first_segment)
        rec.status, rec.method, rec.keyframe, rec.new_keyframe_id = "ok", "first_frame", new.kf_id, new.kf_id
        if new.kf_id > 0:  # not found in the map: a segment of its own, placed at the map's origin until joined
            # (keyframe 0 may not be in the index yet: another tracker's, still in the mapper's queue, at the origin)
            index = self.index
            new.T_prev_kf, new.ref_id = se3_inverse(index.pose(0)) if index is not None and len(index) else np.eye(4), 0
            rec.segment = new.segment
            rec.note = ("not relocalized in the map: this session begins a segment of its own, placed at the map's "
                        "origin until a loop closure or a relocalization joins it")
            logger.info("frame %d: %s", obs.frame.index, rec.note)
        return FrameResult(obs.frame, np.eye(4), rec, kf_id=new.kf_id, T_kf_cur=np.eye(4), new_keyframe=new)

    def _register(self, obs: Observation, ref: Keyframe, guess: F64, rec: FrameRecord, timed: StageTimer | None = None,
                  **kw: Any) -> RegistrationOutcome | None:
        """A registration whose details go into ``rec``; the outcome when it gave a pose."""
        out = self.registrar.register(obs, ref, guess, timed, **kw)
        rec.registered(out)
        return out if out.success else None

    def _register_to_keyframe(
        self, obs: Observation, kf: Keyframe, followed: Followed | None, rec: FrameRecord, timed: StageTimer
    ) -> tuple[Observation, RegistrationOutcome | None]:
        """The frame registered to the current keyframe: by flow tracks of its keypoints while they last (the
        frame's own features are extracted only when they do not), else by the frame's features. ``followed``:
        the keyframe's tracks followed into the frame (None: none followed, the frame was observed with its features)."""
        guess = self._T_kf_last @ self._velocity
        outcome = None
        if followed is not None:
            assert self.flow is not None and kf.features is not None
            with timed("flow"):
                tracked = self.flow.finish(obs.frame, kf.features, followed)
            if tracked is not None:
                rec.n_tracked = len(tracked[1])
                outcome = self._register(replace(obs, features=tracked[0]), kf, guess, rec, timed, matches=tracked[1])
            if outcome is not None and outcome.inliers is not None:
                self.flow.keep_only(outcome.inliers[1])
                return obs, outcome
            rec.flow, outcome = "fallback", None  # too few tracks, or no motion estimate from them
            obs = self._with_features(obs, rec, timed)
        outcome = self._register(obs, kf, guess, rec, timed)
        self._seed_flow(kf, obs.frame, outcome)
        return obs, outcome

    def _tracked(self, obs: Observation, kf: Keyframe, outcome: RegistrationOutcome, rec: FrameRecord,
                 timed: StageTimer) -> FrameResult:
        """Chain the registered frame onto its keyframe; then, where the policy asks for a new keyframe, return to
        an earlier one instead, or make it."""
        assert outcome.T is not None and outcome.information is not None
        stamp = obs.frame.timestamp
        self._lost_in_row = 0
        T_kf_cur = outcome.T
        T_map_cam = kf.T_world_kf @ T_kf_cur
        self._velocity = se3_inverse(self._T_kf_last) @ T_kf_cur
        self._velocity_dt, self._t_last = stamp - self._t_last, stamp
        self._T_kf_last = T_kf_cur
        rec.status, rec.keyframe, rec.segment = "ok", kf.kf_id, kf.segment
        T_world_cam = self._T_odom_map @ T_map_cam
        result = FrameResult(obs.frame, T_world_cam, rec, kf_id=kf.kf_id, T_kf_cur=T_kf_cur,
                             keypoints=obs.features.keypoints_px if obs.features is not None else None,
                             inliers=outcome.inliers[0] if outcome.inliers is not None else None)
        if not call_plugin(self.policy, "is_keyframe", T_kf_cur, stamp - self._kf_since, outcome.overlap):
            return result
        if self.registrar.registration is None:  # without ICP a return is verified by features
            obs = self._with_features(obs, rec, timed)
        with timed("revisit"):  # a frame followed by flow has no features: ICP alone, from its pose
            back = self._revisit(obs, kf, T_map_cam, rec)
        if back is not None:
            old, there = back
            assert there.T is not None and there.information is not None
            T_old_cur = there.T
            result.revisit = Edge(kf.kf_id, old.kf_id, T_kf_cur @ se3_inverse(T_old_cur),
                                  chained_information(outcome.information, there.information), "revisit")
            # the raw chain goes on from this frame's chained pose; the keyframe world follows ``old``
            self._T_odom_map = T_world_cam @ se3_inverse(old.T_world_kf @ T_old_cur)
            self._switch(old, T_old_cur, stamp)
            self._seed_flow(old, obs.frame, there)
            rec.keyframe = old.kf_id
            result.kf_id, result.T_kf_cur = old.kf_id, T_old_cur
        else:
            obs = self._with_features(obs, rec, timed)  # a new keyframe needs its own
            new = self._make_keyframe(obs, T_map_cam)
            new.T_prev_kf, new.information, new.ref_id = T_kf_cur, outcome.information, kf.kf_id
            rec.new_keyframe_id = new.kf_id
            result.new_keyframe = new
            result.kf_id, result.T_kf_cur = new.kf_id, np.eye(4)
        return result

    def _new_segment(self, obs: Observation, rec: FrameRecord, kf: Keyframe) -> FrameResult:
        """Restart tracking at this frame: a keyframe of a new segment, placed where tracking was lost (its
        relation to the map is unknown until the mapper joins the segments by a verified edge)."""
        lost = self._lost_in_row
        T_map = kf.T_world_kf @ self._T_kf_last  # the last tracked pose
        new = self._make_keyframe(obs, T_map, segment=self.ids.segment())
        new.T_prev_kf, new.ref_id = self._T_kf_last, kf.kf_id
        self._velocity, self._velocity_dt = np.eye(4), None
        self._t_last = obs.frame.timestamp
        self._lost_in_row = 0
        rec.lost_reason = rec.failure_reason()
        rec.status, rec.method, rec.keyframe, rec.segment = "ok", "new_segment", new.kf_id, new.segment
        rec.new_keyframe_id = new.kf_id
        rec.note = (f"tracking restarted after {lost} lost frames: segment {new.segment} starts here, placed where "
                    "tracking was lost until an edge joins it to the map")
        logger.info("frame %d: %s", obs.frame.index, rec.note)
        return FrameResult(obs.frame, self._T_odom_map @ T_map, rec, kf_id=new.kf_id, T_kf_cur=np.eye(4), new_keyframe=new)

    # -- earlier keyframes -------------------------------------------------------------------------------
    def _revisit(
        self, obs: Observation, current: Keyframe, T_map_cam: F64, rec: FrameRecord, n_candidates: int = 2
    ) -> tuple[Keyframe, RegistrationOutcome] | None:
        """An earlier keyframe this frame is close enough to for the policy to keep tracking against it, and
        the frame's registration to it, seeded with the current pose estimate.

        The ``n_candidates`` nearest keyframes by that estimate are tried even where it puts them beyond the
        policy's thresholds: the estimate has drifted by as much as the return would correct, and only the
        registration tells (benchmarks/pipeline.py --set source.stride=3 shows what ruling them out costs)."""
        if self.index is None or not self.mapping.revisit:
            return None
        candidates = [o for o in self.index.nearest(T_map_cam, current.segment) if o.kf_id != current.kf_id]
        for other in candidates[:n_candidates]:
            out = self.registrar.register(obs, other, se3_inverse(other.T_world_kf) @ T_map_cam)
            if not out.success or (self.registrar.registration is not None and out.method != "icp"):
                continue  # dense confirmation is required where a registration stage exists
            assert out.T is not None
            if not call_plugin(self.policy, "is_keyframe", out.T, 0.0, out.overlap):
                rec.revisited = other.kf_id
                return other, out
        return None

    def _relocalize(self, obs: Observation, rec: FrameRecord, timed: StageTimer) -> tuple[Keyframe, RegistrationOutcome] | None:
        """A lost frame registered to the earlier keyframes that look most alike (verified like a loop closure:
        ``mapping.loop_min_inliers``); on success tracking goes on from there."""
        if self.index is None:
            return None
        lost_reason = rec.failure_reason()
        with timed("relocalization"):
            found = self._look_alike(obs, rec)
        if found is None:
            return None
        kf, outcome = found
        assert outcome.T is not None
        self._switch(kf, outcome.T, obs.frame.timestamp)
        self._velocity, self._velocity_dt = np.eye(4), None
        outcome = replace(outcome, overlap=0.0)
        rec.lost_reason = lost_reason
        logger.info("frame %d: relocalized to keyframe %d (lost: %s)", obs.frame.index, kf.kf_id, lost_reason)
        self._seed_flow(kf, obs.frame, outcome)
        return kf, outcome

    def _look_alike(self, obs: Observation, rec: FrameRecord) -> tuple[Keyframe, RegistrationOutcome] | None:
        assert self.index is not None
        m = self.mapping
        candidates = self.index.look_alike(obs.frame, obs.features, m.loop_candidates + 1)
        if candidates is None:  # no place recognizer
            return None
        tried = []
        for other, score in candidates:
            if score < m.loop_min_similarity:
                continue
            self.index.touch(other.kf_id)
            out = self.registrar.register(obs, other, np.eye(4))
            tried.append(other.kf_id)
            if out.success and (out.n_inliers or 0) >= m.loop_min_inliers:
                rec.relocalized_to, rec.method, rec.n_inliers = other.kf_id, out.method, out.n_inliers
                return other, out
        rec.relocalization = f"no earlier keyframe confirmed (tried {tried or 'none'})"
        return None

    # -- helpers -----------------------------------------------------------------------------------------
    def velocity(self) -> F64 | None:
        """The camera's body velocity by the motion model (``body_velocity`` of the last relative motion between
        consecutive tracked frames); None before there is one."""
        return body_velocity(self._velocity, self._velocity_dt)

    def _with_features(self, obs: Observation, rec: FrameRecord, timed: StageTimer) -> Observation:
        """The observation with its own features (extracted now if it was followed by flow)."""
        if obs.features is None and self.registrar.features is not None:
            obs = self.registrar.with_features(obs, timed)
            assert obs.features is not None
            rec.n_keypoints = len(obs.features)
        return obs

    def _seed_flow(self, kf: Keyframe, frame: RGBDFrame, registered: RegistrationOutcome | None) -> None:
        """Follow ``kf`` from this frame, as registered to it (None: not registered, the tracks end)."""
        if self.flow is not None:
            self.flow.restart(kf.kf_id, frame, kf.features, registered.inliers if registered else None,
                              registered.T if registered else None)

    def _make_keyframe(self, obs: Observation, T_world: F64, segment: int | None = None) -> Keyframe:
        """A new keyframe, in the current keyframe's segment unless ``segment`` is given."""
        if segment is None:
            segment = self.keyframe.segment if self.keyframe is not None else 0
        feats = obs.features
        kf = Keyframe(self.ids.keyframe(), obs.frame, feats, obs.prepared, T_world, segment=segment)
        if self.flow is not None and feats is not None:
            ok = np.flatnonzero(feats.has_depth)
            self.flow.seed(kf.kf_id, obs.frame, feats.keypoints_px[ok], ok)
        self._switch(kf, np.eye(4), obs.frame.timestamp)
        return kf

    def _switch(self, kf: Keyframe, T_kf_cur: F64, stamp: float) -> None:
        self.keyframe, self._T_kf_last, self._kf_since = kf, T_kf_cur, stamp

    def _fail(self, frame: RGBDFrame, rec: FrameRecord, reason: str) -> FrameResult:
        self._lost_in_row += 1
        rec.status, rec.reason = "lost", reason
        return FrameResult(frame, None, rec)
