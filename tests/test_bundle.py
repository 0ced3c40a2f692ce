"""Landmarks and bundle adjustment: the GTSAM adjuster on problems with a known answer, the landmark map's
association and culling, and a run with the stage on."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from slamkit_plugins.mapping.bundle import GtsamBundle, GtsamBundleConfig

from slamkit.contract.settings import MappingSettings
from slamkit.core.geometry import se3_from_vector
from slamkit.core.types import BundleProblem, BundleSolution, CameraModel, Features, RGBDFrame
from slamkit.mapping.landmarks import LandmarkMap
from slamkit.testing import bundle_problem, run_synthetic


def _pose_errors(poses: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> float:
    return max(float(np.linalg.norm(poses[k][:3, 3] - truth[k][:3, 3])) for k in truth)


def test_the_adjustment_recovers_the_true_poses_from_a_perturbed_start() -> None:
    problem, truth, points = bundle_problem(n_keyframes=5, n_points=300, noise_px=0.5, perturb=0.02)
    start_error = _pose_errors(problem.poses, truth)
    solution = GtsamBundle().adjust(problem, final=True)
    assert start_error > 0.01
    assert _pose_errors(solution.poses, truth) < 0.002
    assert np.array_equal(solution.poses[0], problem.poses[0]) or np.allclose(solution.poses[0], problem.poses[0], atol=1e-8)
    assert np.median(np.linalg.norm(solution.points - points, axis=1)) < 0.005
    assert solution.final_error < solution.initial_error


def test_gross_outliers_are_rejected_and_do_not_pull_the_solution() -> None:
    problem, truth, _ = bundle_problem(n_keyframes=5, n_points=300, outliers=60, seed=1)
    solution = GtsamBundle().adjust(problem, final=True)
    assert _pose_errors(solution.poses, truth) < 0.003
    moved = np.zeros(len(problem), bool)  # the outliers are the observations moved 30 px: find them by their error
    clean, _, _ = bundle_problem(n_keyframes=5, n_points=300, outliers=0, seed=1)
    moved = np.abs(problem.obs_uv - clean.obs_uv).max(axis=1) > 10
    assert moved.sum() == 60
    assert not solution.inliers[moved].any()
    assert solution.inliers[~moved].mean() > 0.95


def test_the_measured_depth_holds_the_scale_where_pixels_alone_cannot() -> None:
    """Two keyframes only: without depth the baseline's length is free (pixels fix directions only)."""
    problem, truth, _ = bundle_problem(n_keyframes=2, n_points=200, perturb=0.01, seed=2)
    solution = GtsamBundle().adjust(problem, final=True)
    assert abs(np.linalg.norm(solution.poses[1][:3, 3]) - np.linalg.norm(truth[1][:3, 3])) < 0.002
    weak = GtsamBundle(GtsamBundleConfig(depth_sigma_1m_m=10.0)).adjust(problem, final=True)
    assert abs(np.linalg.norm(weak.poses[1][:3, 3]) - 0.1) > abs(np.linalg.norm(solution.poses[1][:3, 3]) - 0.1)


def _features(points_cam: np.ndarray, camera: CameraModel, descriptors: np.ndarray) -> Features:
    uv = np.column_stack([camera.fx * points_cam[:, 0] / points_cam[:, 2] + camera.cx,
                          camera.fy * points_cam[:, 1] / points_cam[:, 2] + camera.cy]).astype(np.float32)
    return Features(uv, descriptors, points_cam.astype(np.float32))


def _frame(camera: CameraModel, index: int) -> RGBDFrame:
    """A keyframe whose images were let go (1x1): its features' own points are its keypoints' points."""
    return RGBDFrame(index, float(index), np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.float32), camera)


def test_landmarks_are_found_again_culled_when_not_and_follow_their_anchor() -> None:
    rng = np.random.default_rng(0)
    cam = CameraModel(640, 480, 525.0, 525.0, 319.5, 239.5)
    n = 200
    world = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(1.5, 3.0, n)])
    desc = rng.integers(0, 255, (n, 128)).astype(np.float32)
    poses = {0: np.eye(4), 1: se3_from_vector(np.r_[0, 0.02, 0, 0.05, 0, 0]), 2: se3_from_vector(np.r_[0, 0.04, 0, 0.1, 0, 0])}
    lm = LandmarkMap(MappingSettings())
    first = lm.add_keyframe(0, _features(world, cam, desc), _frame(cam, 0), poses, set())
    assert first.created == n and first.matched == 0
    # keyframe 1 sees the same points (the descriptors a little changed) and 50 new ones
    T = poses[1]
    seen = (world - T[:3, 3]) @ T[:3, :3]
    fresh = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.4, 0.4, 50), rng.uniform(1.5, 3.0, 50)])
    d1 = np.concatenate([desc + rng.normal(0, 5, desc.shape), rng.integers(0, 255, (50, 128))]).astype(np.float32)
    inside = (np.abs(seen[:, 0] / seen[:, 2]) < 0.6) & (np.abs(seen[:, 1] / seen[:, 2]) < 0.45)
    second = lm.add_keyframe(1, _features(np.concatenate([seen, fresh]), cam, d1), _frame(cam, 1), poses, {0})
    assert second.matched >= 0.95 * inside.sum()
    assert second.created == 50 + (n - second.matched)
    # keyframes 2 and 3 see nothing of it: what keyframe 1 made and was never seen again is culled
    other = np.column_stack([rng.uniform(-0.5, 0.5, 30), rng.uniform(-0.4, 0.4, 30), rng.uniform(1.5, 3.0, 30)])
    other_desc = rng.integers(0, 255, (30, 128)).astype(np.float32)
    poses[3] = poses[2]
    lm.add_keyframe(2, _features(other, cam, other_desc), _frame(cam, 2), poses, {0, 1})
    lm.add_keyframe(3, _features(other + 5.0, cam, other_desc[::-1].copy()), _frame(cam, 3), poses, {1, 2})
    assert lm.culled >= 50
    n_obs = np.bincount(lm.o_lm, minlength=len(lm))
    assert (n_obs[lm.anchor <= 1] >= 2).all()  # the survivors of keyframes 0 and 1 were seen twice
    # a landmark lives in its anchor's frame: moving keyframe 0 moves its landmarks with it
    moved = {**poses, 0: se3_from_vector(np.r_[0, 0, 0, 1.0, 0, 0])}
    mine = np.flatnonzero(lm.anchor == 0)
    assert np.allclose(lm.positions(moved, mine) - lm.positions(poses, mine), [1.0, 0, 0])


@pytest.mark.slow
def test_a_run_with_bundle_adjustment_reports_its_landmarks(tmp_path: Path) -> None:
    result = run_synthetic(tmp_path / "run", ["bundle_adjustment.type=gtsam", "source.n_frames=30"])
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    ba = stats["mapping"]["bundle_adjustment"]
    assert result.tracked == 30
    assert ba["landmarks"] > 100 and ba["observations"] > 1.5 * ba["landmarks"]
    assert ba["global"]["final_error"] < ba["global"]["initial_error"]
    assert ba["global"]["inlier_fraction"] > 0.95
    assert not ba["failed"]


def test_switching_it_off_leaves_no_landmarks(tmp_path: Path) -> None:
    run_synthetic(tmp_path / "run", ["bundle_adjustment=null"])
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["mapping"]["bundle_adjustment"] is None


def test_a_single_held_keyframe_stays_where_it_is() -> None:
    problem, _, _ = bundle_problem(n_keyframes=1, n_points=50, perturb=0.0)
    solution = GtsamBundle().adjust(problem, final=False)
    assert np.allclose(solution.poses[0], problem.poses[0])


def test_a_failed_adjustment_is_said_and_the_mapper_keeps_the_graphs_poses() -> None:
    from slamkit.core.errors import RegistrationError
    from slamkit.frontend.keyframe import Keyframe
    from slamkit.mapping.adjustment import Adjustment

    problem, _, _ = bundle_problem(n_keyframes=3, n_points=100)

    class Failing(GtsamBundle):
        def adjust(self, problem: BundleProblem, *, final: bool) -> BundleSolution:
            raise RegistrationError("bundle adjustment failed: planted")

    adjustment = Adjustment(Failing(), MappingSettings())
    cam = problem.camera
    for k in range(2):
        world = np.column_stack([np.linspace(-0.5, 0.5, 60), np.linspace(-0.3, 0.3, 60), np.full(60, 2.0)])
        desc = np.random.default_rng(k).integers(0, 255, (60, 128)).astype(np.float32)
        kf = Keyframe(k, _frame(cam, k), _features(world, cam, desc), None, np.eye(4))
        adjustment.add_keyframe(kf, {0: np.eye(4), 1: np.eye(4)}, [])
    poses = {0: np.eye(4), 1: np.eye(4)}
    assert adjustment.finish(poses, []) == poses
    assert adjustment.failed and all(f.endswith("planted") for f in adjustment.failed)
    assert adjustment.summary()["global"] is None


@pytest.mark.slow
@pytest.mark.real_data
def test_a_busy_mapper_gives_the_same_trajectory_with_bundle_adjustment(tmp_path: Path, monkeypatch) -> None:
    """The mapper's thread as slow as on a loaded machine (each keyframe 0.3 s late) changes nothing: the run waits
    for it at the frames where tracking must see its keyframes (mapping.keyframe_lag_frames). On the rpy excerpt,
    whose hand-held motion returns to earlier keyframes often, the asynchronous mode gave another trajectory."""
    import time

    from conftest import real_sequence

    import slamkit
    from slamkit.mapping.mapper import Mapper

    rec = real_sequence("tum_fr1_rpy_head150")

    def run(name: str, *overrides: str) -> Any:
        session = slamkit.Session.open(rec, overrides=["bundle_adjustment.type=gtsam", "pipeline.progress=false", *overrides])
        return session.run(tmp_path / name, progress=False)

    idle = run("idle")
    assert idle.stats["calibration"]["depth_latency"]["determined"]
    # (the camera file the run wrote reproduces its pairing without measuring the latency again)
    camera = f"source.camera={tmp_path / 'idle' / 'run_camera.yaml'}"
    real = Mapper._add_keyframe

    def busy(self: Mapper, kf: Any) -> None:
        time.sleep(0.3)
        real(self, kf)

    monkeypatch.setattr(Mapper, "_add_keyframe", busy)
    loaded = run("busy", camera)
    assert "calibration" not in loaded.stats
    assert (tmp_path / "idle" / "trajectory.txt").read_bytes() == (tmp_path / "busy" / "trajectory.txt").read_bytes()
    assert loaded.stage_ms["mapper_wait"]["mean"] > idle.stage_ms["mapper_wait"]["mean"] + 10  # it did wait
    assert idle.stats["mapping"]["revisits"] > 5  # tracking did go back to keyframes the mapper had
