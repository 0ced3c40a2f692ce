"""Calibration with synthetic data whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

import slamkit
from slamkit.cli import main
from slamkit.core.errors import DataError
from slamkit.core.geometry import se3
from slamkit.core.types import CameraModel
from slamkit.session.session import Session
from slamkit.testing import resolve
from slamkit.tools.calibration import (
    calibrate_intrinsics,
    edge_alignment_px,
    fit_depth_correction,
    kinect_disparity_to_m,
    render_checkerboard,
)

TRUE = CameraModel(640, 480, 531.0, 528.5, 322.4, 243.1, (0.12, -0.25, 0.001, -0.0008, 0.08))


def _views(n=8, seed=0):
    rng = np.random.default_rng(seed)
    views = {}
    for k in range(n):
        R = Rotation.from_euler("xyz", rng.uniform(-0.45, 0.45, 3)).as_matrix()
        center = np.array([0.1, 0.075, 0.0])  # board centre (9x6 inner corners of 2.5 cm)
        t = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.08, 0.08), rng.uniform(0.45, 0.8)]) - R @ center
        views[f"view{k}.png"] = render_checkerboard(TRUE, se3(R, t), 9, 6, 0.025)
    return views


def test_intrinsics_recovered_from_rendered_checkerboards():
    res = calibrate_intrinsics(_views(), 9, 6, 0.025)
    c = res.camera
    assert res.rms_px < 0.3 and not res.rejected
    assert all(err < 0.5 for err in res.per_image_px.values()), res.per_image_px
    assert c.fx == pytest.approx(TRUE.fx, rel=0.01) and c.fy == pytest.approx(TRUE.fy, rel=0.01)
    assert c.cx == pytest.approx(TRUE.cx, abs=3) and c.cy == pytest.approx(TRUE.cy, abs=3)
    assert c.distortion[0] == pytest.approx(TRUE.distortion[0], abs=0.05)


def test_images_without_the_board_are_named_and_too_few_views_is_an_error():
    views = _views(4)
    views["blank.png"] = np.full((480, 640), 128, np.uint8)
    res = calibrate_intrinsics(views, 9, 6, 0.025)
    assert res.rejected == ["blank.png"]
    with pytest.raises(DataError, match=r"found in 2 of 3 images \(not found in: blank.png\); need at least 3, so 1 more"):
        calibrate_intrinsics({k: views[k] for k in ["view0.png", "view1.png", "blank.png"]}, 9, 6, 0.025)
    with pytest.raises(DataError, match="different sizes"):
        calibrate_intrinsics({"a": views["view0.png"], "b": views["view1.png"][:200]}, 9, 6, 0.025)


def test_calibrate_intrinsics_cli_writes_a_camera_file_every_source_accepts(tmp_path, capsys):
    import cv2

    paths = []
    for name, img in _views(6).items():
        cv2.imwrite(str(tmp_path / name), img)
        paths.append(str(tmp_path / name))
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", "intrinsics", *paths, "--board", "9x6", "--square", "0.025", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "overall RMS" in text and text.count("reprojection RMS") == 6
    from slamkit.io.camera_files import load_camera_file

    cam = load_camera_file(out)
    assert cam.fx == pytest.approx(TRUE.fx, rel=0.01)


def test_depth_correction_recovered_from_a_distorted_sensor():
    """A sensor that reads z_m = 0.98 z + 0.02 - 0.01 z^2 (scale, offset, quadratic): recover the inverse map."""
    rng = np.random.default_rng(0)
    z_true = np.repeat(np.linspace(0.6, 4.0, 12), 20)
    z_meas = 0.98 * z_true + 0.02 - 0.01 * z_true**2 + rng.normal(0, 0.001, z_true.shape)
    fit = fit_depth_correction(z_meas, z_true, max_degree=3)
    assert fit.degree >= 2  # the quadratic term is needed and cross-validation sees it
    assert fit.cv_rmse_m < 0.003 and fit.candidates[1] > 2 * fit.candidates[fit.degree]
    err = fit.apply(z_meas) - z_true
    assert np.sqrt(np.mean(err**2)) < 0.002
    lin = fit_depth_correction(0.97 * (z_true - 0.05) + rng.normal(0, 0.001, z_true.shape), z_true, degree=1)
    assert lin.thesis_S == pytest.approx(1 / 0.97, rel=0.01) and lin.thesis_MinD == pytest.approx(0.05 * 0.97, abs=0.003)


def test_depth_fit_bad_input():
    with pytest.raises(DataError, match="at 1 distinct distance"):
        fit_depth_correction(np.full(10, 2.0), np.full(10, 2.1))
    with pytest.raises(DataError, match="positive"):
        fit_depth_correction(np.array([1.0, -2.0, 3.0, 4.0]), np.array([1.0, 2.0, 3.0, 4.0]))


def test_depth_table_cli_and_the_correction_plugin(tmp_path, capsys):
    z = np.linspace(0.5, 4.0, 15)
    table = tmp_path / "table.csv"
    table.write_text("measured,true\n" + "".join(f"{1.03 * v - 0.01:.5f},{v:.5f}\n" for v in z))
    cam = tmp_path / "cam.yaml"
    assert main(["calibrate", "depth", "--table", str(table), "--camera-file", str(cam)]) == 0
    assert "thesis linear model" in capsys.readouterr().out
    from slamkit.testing import resolve

    cfg = resolve(["source.type=synthetic", f"preprocess=[{{type: depth_correction, camera_file: {cam}}}]"])
    pre = cfg.stages["preprocess"][0].build()
    from slamkit.core.types import RGBDFrame

    frame = RGBDFrame(0, 0.0, np.zeros((2, 2, 3), np.uint8), np.array([[1.03 * 2.0 - 0.01, 0]], np.float32).repeat(2, 0),
                      CameraModel(2, 2, 1, 1, 1, 1))
    out = pre.apply(frame).depth_m
    assert out[0, 0] == pytest.approx(2.0, abs=1e-4) and out[0, 1] == 0
    bad = tmp_path / "bad.csv"
    bad.write_text("1.0 2.0\nabc 3\n")
    assert main(["calibrate", "depth", "--table", str(bad)]) == 2
    assert "bad.csv:2: not a number" in capsys.readouterr().err


def test_kinect_raw_disparity():
    z = kinect_disparity_to_m(np.array([600, 800, 1000, 2047]))
    assert z[0] == pytest.approx(0.672, abs=0.002) and z[1] == pytest.approx(1.144, abs=0.002) and z[3] == 0
    assert np.all(np.diff(z[:3]) > 0)


def test_registration_check_sees_a_shifted_depth_image():
    from slamkit_plugins.sources.synthetic import Renderer

    from slamkit.testing import resolve

    src = resolve(["source.type=synthetic", "source.width=320", "source.height=240"]).build_source()
    color, depth, _ = Renderer(src.scene, src.camera).render(src.poses[0])
    import cv2

    gray = cv2.cvtColor(color, cv2.COLOR_BGR2GRAY)
    good, n, _ = edge_alignment_px(gray, depth)
    shifted, _, (dx, dy) = edge_alignment_px(gray, np.roll(depth, 4, axis=1))
    assert n > 100 and good <= 1.0, good
    assert shifted == pytest.approx(4.0, abs=1.0) and dx == pytest.approx(-4, abs=1), (shifted, dx, dy)


def test_relpose_prints_the_angle_between_two_frames(capsys):
    from pathlib import Path

    from slamkit.core.geometry import rotation_angle_deg, se3_inverse
    from slamkit.io.trajectory import read_tum

    sample = Path(__file__).parents[1] / "recordings" / "sample_room"
    assert main(["relpose", str(sample), "0", "10"]) == 0
    out = capsys.readouterr().out
    angle = float(out.split("rotation: ")[1].split(" deg")[0])
    _, T = read_tum(sample / "groundtruth.txt")
    truth = rotation_angle_deg((se3_inverse(T[0]) @ T[10])[:3, :3])
    assert angle == pytest.approx(truth, abs=0.1) and "translation:" in out
    assert main(["relpose", str(sample), "0", "99"]) == 2
    assert "has no frame 99" in capsys.readouterr().err


def test_unregistered_depth_camera_is_registered_to_colour(tmp_path):
    """7-Scenes-style: a separate depth camera (other intrinsics, 2.5 cm to the side, slightly turned); the
    camera file's depth_camera and T_color_depth let the TUM source register depth to colour."""
    import cv2
    import yaml
    from slamkit_plugins.sources.synthetic import Renderer

    from slamkit.core.camera import camera_to_dict
    from slamkit.testing import resolve

    src = resolve(["source.type=synthetic", "source.width=320", "source.height=240"]).build_source()
    color_cam = src.camera
    depth_cam = CameraModel(256, 192, 230.0, 231.0, 127.5, 95.5, (), 5000.0)
    T_color_depth = se3(Rotation.from_euler("y", 1.5, degrees=True).as_matrix(), [0.025, 0.0, 0.0])
    T_wc = src.poses[0]
    color, true_depth, _ = Renderer(src.scene, color_cam).render(T_wc)
    _, raw_depth, _ = Renderer(src.scene, depth_cam).render(T_wc @ T_color_depth)
    root = tmp_path / "unregistered"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    cv2.imwrite(str(root / "rgb" / "0.png"), color)
    cv2.imwrite(str(root / "depth" / "0.png"), np.round(raw_depth * 5000).astype(np.uint16))
    (root / "rgb.txt").write_text("1.0 rgb/0.png\n")
    (root / "depth.txt").write_text("1.0 depth/0.png\n")
    cam = camera_to_dict(color_cam)
    cam["depth_camera"] = {k: v for k, v in camera_to_dict(depth_cam).items() if k != "depth_scale"}
    cam["T_color_depth"] = T_color_depth.tolist()
    (root / "camera.yaml").write_text(yaml.safe_dump(cam))
    frame = next(iter(Session.open(root).source().frames()))
    assert frame.depth_m.shape == (240, 320)
    both = (frame.depth_m > 0) & (true_depth > 0)
    assert both.mean() > 0.6
    err = np.abs(frame.depth_m[both] - true_depth[both])
    assert np.median(err) < 0.005, np.median(err)  # registered; unregistered it would be centimetres off
    naive = cv2.resize(raw_depth, (320, 240), interpolation=cv2.INTER_NEAREST)
    assert np.median(np.abs(naive[both] - true_depth[both])) > 3 * np.median(err)


def test_charuco_intrinsics_from_rendered_boards(tmp_path, capsys):
    import cv2

    from slamkit.tools.calibration import Charuco, render_charuco

    spec = Charuco(7, 5, 0.04, 0.03)
    rng = np.random.default_rng(3)
    paths = []
    for k in range(7):
        R = Rotation.from_euler("xyz", rng.uniform(-0.4, 0.4, 3)).as_matrix()
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.07, 0.07), rng.uniform(0.55, 0.85)]) - R @ [0.14, 0.1, 0]
        p = tmp_path / f"charuco_{k}.png"
        cv2.imwrite(str(p), render_charuco(TRUE, se3(R, t), spec))
        paths.append(str(p))
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", "intrinsics", *paths, "--board", "charuco:7x5", "--square", "0.04", "--marker", "0.03",
                 "--out", str(out)]) == 0
    from slamkit.io.camera_files import load_camera_file

    cam = load_camera_file(out)
    assert cam.fx == pytest.approx(TRUE.fx, rel=0.015) and cam.fy == pytest.approx(TRUE.fy, rel=0.015)
    assert "overall RMS" in capsys.readouterr().out


def test_depth_correction_from_rgbd_frames_of_a_checkerboard(tmp_path, capsys):
    """Frames of a board at six distances, depth read through a known distortion; the board pose (solvePnP)
    gives the true distance and `calibrate depth RECORDING` recovers the correction."""
    import cv2

    from slamkit.core.types import RGBDFrame
    from slamkit.io.tum_folder import write_tum_folder
    from slamkit.tools.calibration import _board_hits

    cam = CameraModel(640, 480, 531.0, 528.5, 322.4, 243.1, (), 5000.0)
    frames, k = [], 0
    for z0 in (0.6, 0.9, 1.2, 1.5, 1.8, 2.1):
        for tilt in (-0.2, 0.25):
            R = Rotation.from_euler("xy", [tilt, 0.15]).as_matrix()
            T = se3(R, np.array([0.0, 0.0, z0]) - R @ [0.24, 0.15, 0.0])  # 9x6 corners of 6 cm, centred
            gray = render_checkerboard(cam, T, 9, 6, 0.06)
            _p_board, hit = _board_hits(cam, T)
            # depth of the board plane along the optical axis, then the sensor's distortion
            u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
            rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=2).reshape(-1, 3)
            n, t = T[:3, 2], T[:3, 3]
            z = ((n @ t) / (rays @ n)).reshape(480, 640)
            z_meas = np.where(hit.reshape(480, 640), 0.98 * z + 0.02 - 0.01 * z**2, 0).astype(np.float32)
            frames.append(RGBDFrame(k, 100.0 + k / 30, cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), z_meas, cam))
            k += 1
    rec = tmp_path / "boards"
    write_tum_folder(iter(frames), rec)
    camfile = tmp_path / "cam.yaml"
    assert main(["calibrate", "depth", str(rec), "--board", "9x6", "--square", "0.06", "--camera-file", str(camfile)]) == 0
    out = capsys.readouterr().out
    import yaml

    fit = yaml.safe_load(camfile.read_text())["depth_correction"]
    assert fit["degree"] >= 2, out
    zs = np.linspace(0.6, 2.0, 8)
    measured = 0.98 * zs + 0.02 - 0.01 * zs**2
    corrected = np.polynomial.polynomial.polyval(measured, fit["coefficients"])
    assert np.max(np.abs(corrected - zs)) < 0.004, (corrected - zs, out)


#: a quick sweep (six times the sample's pace, little translation): angular velocity that changes within a few
#: frames, which is what makes a latency observable
FAST_SWEEP = ("source.n_frames=36", "source.speed=6", "source.translation_m=0.05")


def _latency_printed(out: str) -> float:
    import re

    return float(re.search(r"depth latency ([+-][0-9.]+) ms", out).group(1)) / 1000


@pytest.mark.slow
def test_depth_latency_recovered_from_a_recording_whose_depth_lags(tmp_path, capsys):
    from slamkit.testing import make_tum_folder

    rec = make_tum_folder(tmp_path / "lagging", [*FAST_SWEEP, "source.depth_latency_s=0.02"])
    assert main(["calibrate", "latency", str(rec), "--camera-file", str(rec / "camera.yaml")]) == 0
    out = capsys.readouterr().out
    assert _latency_printed(out) == pytest.approx(0.02, abs=0.003)
    assert "--set source.depth_latency_s=0.02" in out
    # written into the folder's camera file, the TUM source pairs by capture time from then on
    source = Session.open(rec).source()
    assert source.depth_latency_s == pytest.approx(_latency_printed(out), abs=1e-4)
    assert source.camera.fx > 0  # the camera file still reads as a camera


@pytest.mark.slow
def test_depth_latency_of_synchronized_streams_is_zero():
    from slamkit.frontend.latency import estimate_depth_latency
    from slamkit.testing import session

    s = session(FAST_SWEEP)
    registrar = s.registrar()
    st = registrar.stages
    est = estimate_depth_latency((registrar.observe(f) for f in s.frames(depth_model=False)), st.matcher, st.registration)
    assert est.determined and abs(est.latency_s) < 0.003
    lo, hi = est.interval_s
    assert lo <= est.latency_s + 0.001 and hi >= est.latency_s - 0.001


def _latency_unknown(folder, to):
    """A copy of the TUM ``folder`` whose camera file does not say its depth latency (as a real recording's)."""
    import shutil

    shutil.copytree(folder, to)
    camera = yaml.safe_load((to / "camera.yaml").read_text())
    del camera["depth_latency_s"]
    (to / "camera.yaml").write_text(yaml.safe_dump(camera))
    return to


@pytest.mark.slow
def test_a_run_estimates_the_depth_latency_it_is_not_given_and_pairs_with_it(tmp_path):
    from slamkit.testing import make_tum_folder

    lagging = make_tum_folder(tmp_path / "lagging", [*FAST_SWEEP, "source.depth_latency_s=0.02"])
    assert yaml.safe_load((lagging / "camera.yaml").read_text())["depth_latency_s"] == 0.02  # (the scene's own)
    rec = _latency_unknown(lagging, tmp_path / "unknown")
    estimate = ["pipeline.depth_latency_frames=36"]  # (estimate: the default)
    paired = slamkit.run(rec, output=tmp_path / "estimated", overrides=estimate)
    by_stamps = slamkit.run(rec, output=tmp_path / "stamps", overrides=["pipeline.depth_latency=given"])
    record = paired.stats["calibration"]["depth_latency"]
    assert record["determined"] and record["applied_s"] == pytest.approx(0.02, abs=0.003), record
    assert "calibration" not in by_stamps.stats
    # the run's config holds what it paired with (it reproduces the run), and pairing by capture time pays
    config = yaml.safe_load((tmp_path / "estimated" / "config.yaml").read_text())
    assert config["source"]["depth_latency_s"] == record["applied_s"]
    ate = [r.stats["evaluation"]["ate"]["rmse_m"] for r in (paired, by_stamps)]
    assert ate[0] < 0.9 * ate[1], ate
    # the run's camera file holds it; a latency given (there, or by source.depth_latency_s) is not estimated again
    camera = tmp_path / "estimated" / "run_camera.yaml"
    assert yaml.safe_load(camera.read_text())["depth_latency_s"] == record["applied_s"]
    given = slamkit.run(rec, output=tmp_path / "given", overrides=[*estimate, f"source.camera={camera}"])
    assert "calibration" not in given.stats
    assert given.stats["evaluation"]["ate"]["rmse_m"] == pytest.approx(ate[0], abs=1e-4)


def test_a_run_whose_start_does_not_determine_the_latency_pairs_by_stamps(small_tum, tmp_path, capsys):
    rec = _latency_unknown(small_tum, tmp_path / "unknown")
    code = main(["run", str(rec), "-o", str(tmp_path / "r")])
    said = capsys.readouterr()
    assert code == 0 and "depth latency: not determined by the first 150 frames" in said.out + said.err
    record = json.loads((tmp_path / "r" / "stats.json").read_text())["calibration"]["depth_latency"]
    assert not record["determined"] and record["applied_s"] == 0.0 and "colour frame pairs" in record["reason"]


@pytest.mark.slow
def test_frames_without_depth_break_the_depth_chain_but_not_the_estimate():
    from slamkit.frontend.latency import estimate_latency_of
    from slamkit.testing import session

    s = session([*FAST_SWEEP, "source.depth_latency_s=0.02"])
    frames = [f.with_depth(np.zeros_like(f.depth_m)) if 16 <= f.index < 19 else f for f in s.frames(depth_model=False)]
    est = estimate_latency_of(s.registrar(), frames)
    assert est.determined and est.latency_s == pytest.approx(0.02, abs=0.004), est.line()


def test_depth_latency_needs_enough_moving_frames(small_tum, capsys):
    assert main(["calibrate", "latency", str(small_tum), "--frames", "6"]) == 2
    assert "colour frame pairs" in capsys.readouterr().err


@pytest.mark.slow
def test_depth_latency_of_a_real_kinect(capsys):
    from conftest import real_sequence

    # fr1_xyz: its depth images fit the motion capture about 20 ms before their stamps and its colour images at
    # theirs (docs/calibration.md); the images alone must find a latency of that size
    assert main(["calibrate", "latency", str(real_sequence("tum_fr1_xyz_head150"))]) == 0
    assert 0.010 < _latency_printed(capsys.readouterr().out) < 0.025


#: a turning sweep (rotation is what makes a disparity gradient observable: the scene crosses the image)
TURNING = ("source.n_frames=60", "source.rotation_deg=25", "source.translation_m=0.05", "source.speed=2")


def _skewed_disparity(frames, gradient):
    """The frames as a sensor with ``gradient`` would read them: 1 / z_read = 1 / z + gx x + gy y."""
    from slamkit.core.sensor import correct_disparity

    return [f.with_depth(correct_disparity(f.depth_m, f.camera, (-gradient[0], -gradient[1]))) for f in frames]


def _disparity_estimate(frames):
    from slamkit.testing import session
    from slamkit.tools.disparity import estimate_disparity_gradient

    st = session(TURNING).registrar().stages
    return estimate_disparity_gradient(frames, st.features, st.matcher, st.estimator, st.registration, gap=4)


@pytest.mark.slow
def test_disparity_gradient_recovered_and_none_found_where_there_is_none():
    from slamkit.testing import SMALL_SYNTHETIC

    frames = list(resolve([*SMALL_SYNTHETIC, *TURNING]).build_source().frames())
    skewed = _disparity_estimate(_skewed_disparity(frames, (0.03, 0.0)))
    assert skewed.determined[0] and skewed.gradient[0] == pytest.approx(0.03, abs=0.008), skewed
    assert abs(skewed.gradient[1]) < 0.01
    clean = _disparity_estimate(frames)
    assert abs(clean.gradient[0]) < 0.008 and abs(clean.gradient[1]) < 0.01, clean


def test_disparity_model_inverts_and_applies_once():
    from dataclasses import replace

    from slamkit.core.projection import pixel_rays
    from slamkit.core.sensor import apply_depth_model, correct_disparity
    from slamkit.testing import SMALL_SYNTHETIC

    frame = next(iter(resolve(SMALL_SYNTHETIC).build_source().frames()))
    g = (0.03, -0.01)
    read = correct_disparity(frame.depth_m, frame.camera, (-g[0], -g[1]))
    valid = frame.depth_m > 0
    rays = pixel_rays(frame.camera)
    # the reading is the true depth's disparity plus the gradient
    assert np.allclose(1 / read[valid], 1 / frame.depth_m[valid] + g[0] * rays[..., 0][valid] + g[1] * rays[..., 1][valid],
                       rtol=1e-5)
    assert np.array_equal(read > 0, valid)  # holes stay holes
    sensed = replace(frame, depth_m=read, camera=replace(frame.camera, disparity_gradient=g))
    once = apply_depth_model(sensed)
    assert np.allclose(once.depth_m[valid], frame.depth_m[valid], rtol=1e-5)
    assert once.camera.disparity_gradient == (0.0, 0.0)
    assert apply_depth_model(once) is once  # nothing left to apply


@pytest.mark.slow
def test_calibrate_disparity_cli_writes_the_camera_file_the_source_reads(tmp_path, capsys):
    from slamkit.io.tum_folder import write_tum_folder
    from slamkit.testing import SMALL_SYNTHETIC

    source = resolve([*SMALL_SYNTHETIC, *TURNING]).build_source()
    rec = tmp_path / "skewed"
    write_tum_folder(_skewed_disparity(list(source.frames()), (0.03, 0.0)), rec, source.ground_truth())
    assert main(["calibrate", "disparity", str(rec), "--gap", "4", "--camera-file", str(rec / "camera.yaml")]) == 0
    out = capsys.readouterr().out
    assert "wrote disparity_gradient into" in out
    cam = Session.open(rec).source().camera
    assert cam.disparity_gradient[0] == pytest.approx(0.03, abs=0.008), out
    assert cam.fx > 0  # the rest of the camera file is as it was


def test_disparity_gradient_needs_a_turning_recording(small_tum, capsys):
    assert main(["calibrate", "disparity", str(small_tum), "--frames", "12"]) == 2
    assert "needs a longer recording" in capsys.readouterr().err


def test_camera_file_rejects_a_bad_disparity_gradient(tmp_path):
    from slamkit.core.errors import ConfigError
    from slamkit.io.camera_files import load_camera_file

    base = "width: 640\nheight: 480\nfx: 525\nfy: 525\ncx: 319.5\ncy: 239.5\n"
    for bad, says in (("[0.03]", "two numbers"), ("[a, b]", "two numbers"), ("[2.0, 0]", "beyond")):
        path = tmp_path / "cam.yaml"
        path.write_text(base + f"disparity_gradient: {bad}\n")
        with pytest.raises(ConfigError, match=says):
            load_camera_file(path)


@pytest.mark.slow
def test_disparity_gradient_of_a_real_kinect(capsys):
    import re

    from conftest import real_sequence

    # fr1_rpy turns, so its gradient is determined without ground truth: 0.026 1/m (fr1_xyz: 0.034). The
    # freiburg1 camera holds their mean, so on top of it little is left
    assert main(["calibrate", "disparity", str(real_sequence("tum_fr1_rpy_head150"))]) in (0, 1)
    out = capsys.readouterr().out
    gx = float(re.search(r"disparity gradient gx ([+-][0-9.]+)", out).group(1))
    assert abs(gx) < 0.012, out
    assert "on top of the camera's +0.0299" in out
