"""The depth camera's rolling shutter: the synthetic source renders one, the pipeline undoes it."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slamkit.cli import main
from slamkit.core.errors import ConfigError
from slamkit.core.geometry import se3_inverse
from slamkit.core.projection import backproject_depth, deskew_points, lift_color_pixels, lift_frame_pixels
from slamkit.session.session import Session
from slamkit.testing import SMALL_SYNTHETIC, make_tum_folder, resolve, run_synthetic

#: a fast hand-held sweep (about 45 deg/s and 0.8 m/s at its fastest), depth read top to bottom over 33 ms
FAST_ROLLING = ("source.speed=4", "source.rotation_deg=25", "source.depth_readout_s=0.033")


def test_deskew_moves_each_row_to_the_frame_time():
    src = resolve([*SMALL_SYNTHETIC, *FAST_ROLLING, "source.n_frames=60", "source.noise=false"]).build_source()
    i = 30
    frame = src.render(i)
    pts, idx = backproject_depth(frame.depth_m, frame.camera)
    rows = idx // frame.camera.width
    # where each point was in the camera at the frame's time: through the pose its row was read at
    T = se3_inverse(src.poses[i])[None] @ src.depth_pose(i)[rows]
    truth = np.einsum("nij,nj->ni", T[:, :3, :3], pts) + T[:, :3, 3]
    velocity = _velocity(src, i)
    raw = np.abs(pts - truth).max()
    assert raw > 0.01  # the shutter bends this frame by centimetres
    assert np.abs(deskew_points(pts, rows, frame.camera, velocity) - truth).max() < 0.05 * raw
    # no velocity, or a global shutter: the points stay where they are
    np.testing.assert_array_equal(deskew_points(pts, rows, frame.camera, None), pts)
    still = replace(frame.camera, depth_readout_s=0.0)
    np.testing.assert_array_equal(deskew_points(pts, rows, still, velocity), pts)


def _velocity(src, i: int) -> np.ndarray:
    """The body velocity at frame ``i``'s time, by central difference of the path."""
    h = 1e-3
    Ta, Tb = src._path(at=np.array([i - h * 30, i + h * 30]))
    D = se3_inverse(Ta) @ Tb
    return np.concatenate([Rotation.from_matrix(D[:3, :3]).as_rotvec(), D[:3, 3]]) / (2 * h)


def test_a_colour_keypoint_is_lifted_with_the_depth_of_its_own_ray_at_the_frame_time():
    """The colour image sees a point at the frame's time; the rolling-shutter depth image sees it elsewhere."""
    over = [*SMALL_SYNTHETIC, *FAST_ROLLING, "source.n_frames=60", "source.noise=false"]
    src, sharp = resolve(over).build_source(), resolve([*over, "source.depth_readout_s=0"]).build_source()
    i = 30
    frame = replace(src.render(i), velocity=_velocity(src, i))
    truth = sharp.render(i).depth_m  # the depth a global shutter reads at the frame's time
    rng = np.random.default_rng(0)
    uv = rng.uniform([20, 20], [frame.camera.width - 20, frame.camera.height - 20], (400, 2))
    rows, cols = np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)
    lifted, as_depth_pixels = lift_color_pixels(frame, uv), lift_frame_pixels(frame, uv)
    ok = np.isfinite(lifted[:, 2]) & np.isfinite(as_depth_pixels[:, 2]) & (truth[rows, cols] > 0)
    err = np.abs(lifted[ok, 2] - truth[rows, cols][ok])
    err_depth_pixels = np.abs(as_depth_pixels[ok, 2] - truth[rows, cols][ok])
    assert ok.sum() > 250
    assert np.median(err) < 0.005 and np.median(err) < 0.5 * np.median(err_depth_pixels)
    # each point lies on its own pixel's ray (a depth pixel's, deskewed, does not)
    cam = frame.camera
    px = np.column_stack([cam.fx * lifted[ok, 0] / lifted[ok, 2] + cam.cx, cam.fy * lifted[ok, 1] / lifted[ok, 2] + cam.cy])
    assert np.abs(px - uv[ok]).max() < 1e-3
    # without a rolling shutter it is the plain lift
    still = replace(frame, velocity=None)
    np.testing.assert_array_equal(lift_color_pixels(still, uv), lift_frame_pixels(still, uv))


@pytest.mark.slow
def test_pipeline_undoes_the_rolling_shutter(tmp_path):
    overrides = [*FAST_ROLLING, "source.n_frames=40"]
    undone = run_synthetic(tmp_path / "on", overrides)
    kept = run_synthetic(tmp_path / "off", [*overrides, "pipeline.rolling_shutter=false"])
    assert undone.lost == kept.lost == 0
    # the skew is most of this sweep's error: undone, a third of it must go at least
    on, off = (s.evaluation["ate"]["rmse_m"] for s in (undone, kept))
    assert on < 0.65 * off, (on, off)
    # each frame records the motion its depth was deskewed by (none for the first two: no motion model yet)
    records = json.loads((tmp_path / "on" / "stats.json").read_text())["per_frame"]
    assert not any("deskew_deg_s" in r for r in records[:2]) and max(r["deskew_deg_s"] for r in records[2:]) > 20
    assert "deskew_deg_s" not in json.loads((tmp_path / "off" / "stats.json").read_text())["per_frame"][5]


def test_readout_travels_with_the_camera_through_tum_and_mcap(tmp_path):
    rec = make_tum_folder(tmp_path / "tum", [*FAST_ROLLING, "source.n_frames=3"])
    tum = Session.open(rec).source()
    assert tum.camera.depth_readout_s == pytest.approx(0.033)
    out = tmp_path / "rec.mcap"
    assert main(["record", str(rec), "--out", str(out), "-q"]) == 0
    mcap = Session.open(out).source()
    assert next(iter(mcap.frames())).camera.depth_readout_s == pytest.approx(0.033)
    # the TUM presets are Kinect v1s; a camera without the key has a global shutter
    assert Session.open(rec, overrides=["source.camera=freiburg1"]).source().camera.depth_readout_s > 0
    assert Session.open(rec, overrides=["source.camera=ros_default"]).source().camera.depth_readout_s == 0


def test_bad_readout_in_a_camera_file_is_named(tmp_path):
    from slamkit.io.camera_files import load_camera_file

    path = tmp_path / "camera.yaml"
    path.write_text("{width: 640, height: 480, fx: 525, fy: 525, cx: 320, cy: 240, depth_readout_s: 3}\n")
    with pytest.raises(ConfigError, match="depth_readout_s"):
        load_camera_file(path)


def test_a_sources_own_velocity_is_kept_and_none_before_any_motion():
    from slamkit.frontend.tracker import Tracker

    cfg = resolve([*SMALL_SYNTHETIC, *FAST_ROLLING, "source.n_frames=3"])
    tracker = Tracker.from_config(cfg)
    frames = list(cfg.build_source().frames())
    motion = tracker.velocity()
    assert motion is None  # no motion model yet: the depth stays as read
    assert tracker.registrar.observe(frames[0], motion).frame.velocity is None
    imu = np.array([0.5, 0.0, 0.0, 0.0, 0.1, 0.0])
    seen = tracker.registrar.observe(replace(frames[1], velocity=imu), np.zeros(6)).frame
    np.testing.assert_array_equal(seen.velocity, imu)  # the source's own goes first
    for f in frames:
        tracker.process(f)
    assert tracker.velocity() is not None and np.linalg.norm(tracker.velocity()[:3]) > 0.1  # rad/s: the sweep turns
