"""Optical-flow tracking of keyframe keypoints between keyframes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from slamkit.core.geometry import se3_inverse, transform_points
from slamkit.frontend.flow import FlowTracker
from slamkit.frontend.record import FrameRecord
from slamkit.frontend.tracker import Tracker
from slamkit.testing import resolve, run_synthetic

SMALL = ["source.type=synthetic", "source.width=320", "source.height=240"]


class _Index:
    """A keyframe index that offers the tracker one keyframe to return to."""

    def __init__(self, keyframe):
        self.keyframe = keyframe

    def nearest(self, T_world_cam, segment, n=3):
        return [self.keyframe]

    def look_alike(self, frame, features, k):
        return None

    def touch(self, kf_id):
        pass


@pytest.fixture(scope="module")
def sequence():
    src = resolve(["source.type=synthetic", "source.width=320", "source.height=240", "source.n_frames=12"]).build_source()
    frames = [src.render(i) for i in range(4)]
    gt = [g.T_world_cam for g in src.ground_truth()[:4]]
    feats = resolve(["source.type=synthetic"]).stage("features").build().extract(frames[0])
    return frames, gt, feats


def test_flow_puts_keypoints_where_the_true_motion_does(sequence):
    frames, gt, feats = sequence
    ok = np.flatnonzero(feats.has_depth)
    flow = FlowTracker(min_tracks=20)
    flow.seed(0, frames[0], feats.keypoints_px[ok], ok)
    for k in (1, 2, 3):
        out = flow.track(frames[k], feats)
        assert out is not None
    tracked, matches = out
    assert len(matches) >= 0.7 * len(ok)
    # where the keyframe's 3D points land in frame 3 under the true motion
    uv = _true_pixels(feats, matches.train_idx, se3_inverse(gt[3]) @ gt[0], frames[3].camera)
    err = np.linalg.norm(tracked.keypoints_px - uv, axis=1)
    assert np.median(err) < 0.5, np.median(err)
    # the tracked points were lifted with frame 3's own depth
    assert np.isfinite(tracked.points_cam).all() and len(tracked) == len(matches)


def test_at_most_max_tracks_are_followed_an_even_share_of_them(sequence):
    frames, _, feats = sequence
    ok = np.flatnonzero(feats.has_depth)
    assert len(ok) > 60
    flow = FlowTracker(min_tracks=20, max_tracks=30)
    flow.seed(0, frames[0], feats.keypoints_px[ok], ok)
    out = flow.track(frames[1], feats)
    assert out is not None and 20 <= len(out[1]) <= 30
    followed = out[1].train_idx
    assert followed.min() < ok[len(ok) // 4] and followed.max() > ok[3 * len(ok) // 4]  # across the list, not its head


def test_flow_gives_up_when_the_view_is_gone(sequence):
    frames, _, feats = sequence
    ok = np.flatnonzero(feats.has_depth)
    flow = FlowTracker(min_tracks=20)
    flow.seed(0, frames[0], feats.keypoints_px[ok], ok)
    covered = dataclasses.replace(frames[1], color=np.zeros_like(frames[1].color))
    assert flow.track(covered, feats) is None
    assert not flow.following(0)


def test_pipeline_follows_keyframes_by_flow_and_extracts_features_on_keyframes_only(tmp_path):
    run_synthetic(tmp_path / "flow")
    run_synthetic(tmp_path / "match", ["pipeline.flow_tracking=false"])
    flow = json.loads((tmp_path / "flow" / "stats.json").read_text())
    match = json.loads((tmp_path / "match" / "stats.json").read_text())
    frames = flow["per_frame"][1:]
    followed = [f for f in frames if "n_tracked" in f and f.get("flow") != "fallback"]
    assert len(followed) >= 0.5 * len(frames)
    # a followed frame computes features only when it becomes a keyframe or returns to one
    assert all(f.get("new_keyframe") or "revisited" in f for f in followed if "n_keypoints" in f)
    assert flow["lost"] == match["lost"] == 0
    ate, ate_match = flow["evaluation"]["ate"]["rmse_m"], match["evaluation"]["ate"]["rmse_m"]
    assert ate < 0.01 and ate < 1.5 * ate_match + 0.002, (ate, ate_match)


def _true_pixels(feats, kf_idx, T_cur_kf, cam):
    p = transform_points(T_cur_kf, feats.points_cam[kf_idx].astype(np.float64))
    return np.stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy], axis=1)


def test_tracks_restart_where_the_keyframe_points_project(sequence):
    """After a return to a keyframe by ICP alone, tracks start at the projections of its 3D keypoints."""
    frames, gt, feats = sequence
    flow = FlowTracker(min_tracks=20)
    flow.seed_projected(0, frames[2], feats, se3_inverse(gt[0]) @ gt[2])
    assert flow.following(0)
    tracked, matches = flow.track(frames[3], feats)
    assert len(matches) >= 0.6 * int(feats.has_depth.sum())
    err = np.linalg.norm(tracked.keypoints_px - _true_pixels(feats, matches.train_idx, se3_inverse(gt[3]) @ gt[0],
                                                              frames[3].camera), axis=1)
    assert np.median(err) < 0.5, np.median(err)
    # a wrong pose puts the projections where the depth disagrees: most are not seeded
    wrong = se3_inverse(gt[0]) @ gt[2] @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1.0]])
    flow.seed_projected(0, frames[2], feats, wrong)
    assert not flow.following(0) or len(flow._tracks.kf_idx) < 0.2 * len(matches)


def test_few_feature_inliers_still_seed_tracks_from_the_registered_pose(sequence):
    """Blur or little texture can leave fewer feature inliers than flow needs while the keyframe's keypoints
    are still in view: the tracks then start where those project at the registered pose."""
    frames, _, _ = sequence
    tracker = Tracker.from_config(resolve(SMALL))
    kf = tracker.process(frames[0]).new_keyframe
    obs = tracker.registrar.observe(frames[2])
    out = tracker.registrar.register(obs, kf, np.eye(4))
    assert out.success and out.inliers is not None
    px, idx = out.inliers
    tracker._seed_flow(kf, obs.frame, dataclasses.replace(out, inliers=(px[:10], idx[:10])))  # as if only ten survived
    assert tracker.flow.following(kf.kf_id)
    assert len(tracker.flow._tracks.kf_idx) > max(tracker.flow.min_tracks, 10)


def test_a_drifted_pose_estimate_does_not_rule_out_returning_to_a_keyframe(sequence):
    """The camera is back at keyframe 0, but the tracked pose has drifted 15 cm from it (beyond the policy's
    10 cm): the return is still tried, and the registration finds it."""
    frames, gt, _ = sequence
    kf0 = Tracker.from_config(resolve(SMALL)).process(frames[0]).new_keyframe
    shift = np.eye(4)
    shift[0, 3] = 0.15
    drifted = dataclasses.replace(kf0, kf_id=1, T_world_kf=kf0.T_world_kf @ shift)  # keyframe 0, as drifted
    tracker = Tracker.from_config(resolve(SMALL), index=_Index(drifted))
    obs = tracker.registrar.observe(frames[1])
    T_true = se3_inverse(gt[0]) @ gt[1]  # frame 1 in keyframe 0, which is the world of the odometry
    rec = FrameRecord(frames[1].index, frames[1].timestamp)
    back = tracker._revisit(obs, dataclasses.replace(kf0, kf_id=2), T_true, rec)
    assert back is not None and back[0].kf_id == 1 and rec.revisited == 1
    assert np.linalg.norm(back[1].T[:3, 3] - T_true[:3, 3]) < 0.01  # the images decide, not the estimate


@pytest.mark.parametrize("max_iterations", [1, 30])
def test_icp_from_the_motion_model_counts_only_if_it_converges(sequence, max_iterations):
    """A frame without texture (no feature estimate) is registered by ICP from the constant-velocity guess;
    unless that ICP converges nothing confirms it, and the frame is lost rather than given a pose."""
    frames, gt, _ = sequence
    tracker = Tracker.from_config(resolve([*SMALL, f"registration.max_iterations={max_iterations}"]))
    tracker.process(frames[0])
    assert tracker.process(frames[1]).tracked
    blank = dataclasses.replace(frames[2], color=np.full_like(frames[2].color, 128))
    out = tracker.process(blank)
    assert out.record.fallback == "constant_velocity"
    if max_iterations == 1:
        assert not out.tracked and "did not converge" in out.record.reason, out.record
    else:
        assert out.tracked and out.record.icp.converged
        T_true = se3_inverse(gt[0]) @ gt[2]
        assert np.linalg.norm(out.T_world_cam[:3, 3] - T_true[:3, 3]) < 0.01


@pytest.mark.parametrize("max_iterations", [1, 30])
def test_a_feature_estimate_with_too_few_inliers_is_only_a_seed_that_icp_must_confirm(sequence, max_iterations):
    """Fewer inliers than pipeline.min_inliers: the estimate is not a pose by itself, but ICP may start from it
    (a large jump where the motion model is far off); the frame counts only if that ICP converges."""
    frames, gt, _ = sequence
    tracker = Tracker.from_config(resolve([*SMALL, "pipeline.min_inliers=1000", "pipeline.flow_tracking=false",
                                           f"registration.max_iterations={max_iterations}"]))
    tracker.process(frames[0])
    out = tracker.process(frames[2])
    assert out.record.initial_guess == "weak_features" and "< pipeline.min_inliers" in out.record.feature_failure
    if max_iterations == 1:
        assert not out.tracked and "did not converge" in out.record.reason, out.record
    else:
        assert out.tracked and out.record.method == "icp"
        T_true = se3_inverse(gt[0]) @ gt[2]
        assert np.linalg.norm(out.T_world_cam[:3, 3] - T_true[:3, 3]) < 0.01
