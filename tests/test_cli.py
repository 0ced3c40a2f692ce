from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slamkit.cli import main
from slamkit.core.evaluation import absolute_trajectory_error
from slamkit.io.trajectory import read_tum


def test_run_on_synthetic_recovers_ground_truth(small_tum, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(small_tum), "--output", str(out), "--quiet"]) == 0
    for name in ("trajectory.txt", "config.yaml", "stats.json"):
        assert (out / name).exists(), name
    t, T = read_tum(out / "trajectory.txt")
    t_gt, T_gt = read_tum(small_tum / "groundtruth.txt")
    assert len(t) == len(t_gt)  # every frame tracked
    ate = absolute_trajectory_error(t, T, t_gt, T_gt)
    assert ate.rmse_m < 0.01  # stated tolerance: 1 cm over a 12-frame hand-held sweep with Kinect noise
    # the first pose is the identity and the chain starts there (camera-to-world, TUM order)
    np.testing.assert_allclose(T[0], np.eye(4), atol=1e-9)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 12 and stats["lost"] == 0
    assert {"features", "flow", "estimation", "icp", "decode"} <= set(stats["stage_ms"])  # flow between keyframes
    assert stats["evaluation"]["ate"]["rmse_m"] == pytest.approx(ate.rmse_m, rel=1e-6)
    assert all(r["n_inliers"] >= 12 for r in stats["per_frame"][1:])
    assert "ATE vs ground truth" in capsys.readouterr().out


def test_version_proves_native_libraries_import(capsys):
    assert main(["--version"]) == 0
    text = capsys.readouterr().out
    assert "slamkit" in text and "gtsam" in text and "small-gicp" in text


def test_plugins_json_lists_builtins_with_origin(capsys):
    assert main(["plugins", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    names = {(r["kind"], r["name"]) for r in rows}
    assert ("registration", "irls") in names and ("source", "tum") in names
    irls = next(r for r in rows if r["name"] == "irls")
    assert irls["origin"] == "slamkit" and "kernel" in irls["config"] and irls["description"]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["run", "/nonexistent/recording"], "recording /nonexistent/recording does not exist"),
        (["run", "--set", "source.type=synthetic", "--set", "registration.type=nope"], "unknown registration plugin 'nope'"),
        (["run", "--set", "source.type=synthetic", "--set", "features.max_features=x"], "features.max_features"),
        (["run", "--config", "/nonexistent.yaml"], "config file /nonexistent.yaml does not exist"),
        (["plugins", "--kind", "sourse"], "did you mean 'source'"),
    ],
)
def test_user_errors_are_one_line_without_traceback(args, expected, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert expected in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_folder_without_rgb_txt(tmp_path, capsys):
    (tmp_path / "depth.txt").write_text("")
    assert main(["run", str(tmp_path)]) == 2
    assert "no source plugin recognizes" in capsys.readouterr().err


def _broken_copy(small_tum, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(small_tum, broken)
    victim = sorted((broken / "rgb").iterdir())[6]
    victim.write_bytes(victim.read_bytes()[:300])  # cut short, as a full disk or a failed copy leaves it
    (broken / "depth" / sorted(p.name for p in (broken / "depth").iterdir())[9]).unlink()  # and a depth image gone
    return broken, victim


def test_unreadable_images_are_lost_frames_and_the_run_goes_on(small_tum, tmp_path):
    broken, victim = _broken_copy(small_tum, tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(broken), "-o", str(out), "-q"]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 12 and stats["lost_frames"] == [6, 9], stats["lost_frames"]
    lost = {r["index"]: r for r in stats["per_frame"] if r["status"] == "lost"}
    assert victim.name in lost[6]["reason"] and "frame 6" in lost[6]["reason"] and lost[6]["unreadable"]
    assert "depth" in lost[9]["reason"] and "No such file" in lost[9]["reason"]
    t, _ = read_tum(out / "trajectory.txt")
    assert len(t) == 10  # the other frames are tracked, the ones after the damage too


def test_on_error_stop_ends_the_run_at_the_first_unreadable_frame(small_tum, tmp_path, capsys):
    broken, victim = _broken_copy(small_tum, tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(broken), "-o", str(out), "-q", "--set", "source.on_error=stop"]) == 2
    err = capsys.readouterr().err
    assert victim.name in err and "frame 6" in err and "Traceback" not in err
    t, _ = read_tum(out / "trajectory.txt")
    assert len(t) == 6  # frames 0..5 were written before the failure
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 6 and "frame 6" in stats["error"]


def test_depth_and_colour_of_different_sizes(small_tum, tmp_path, capsys):
    import shutil

    import cv2

    broken = tmp_path / "sizes"
    shutil.copytree(small_tum, broken)
    d = sorted((broken / "depth").iterdir())[0]
    cv2.imwrite(str(d), np.zeros((100, 100), np.uint16))
    assert main(["run", str(broken), "-o", str(tmp_path / "r"), "-q"]) == 2
    err = capsys.readouterr().err
    assert d.name in err and "is 100x100, the camera 320x240" in err and "set source.camera" in err


def test_frame_without_depth_is_lost_not_invented(small_tum, tmp_path):
    import shutil

    import cv2

    broken = tmp_path / "nodepth"
    shutil.copytree(small_tum, broken)
    d = sorted((broken / "depth").iterdir())[4]
    cv2.imwrite(str(d), np.zeros((240, 320), np.uint16))
    out = tmp_path / "r"
    assert main(["run", str(broken), "-o", str(out), "-q"]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["lost_frames"] == [4]
    assert stats["per_frame"][4]["reason"] == "no valid depth"
    t, _ = read_tum(out / "trajectory.txt")
    assert len(t) == 11


def test_plugin_that_raises_is_named(tmp_path, capsys, monkeypatch):
    from slamkit_plugins.registration.dense import PointToPlane

    def boom(self, *a, **k):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(PointToPlane, "register", boom)
    code = main(["run", "--set", "source.type=synthetic", "--set", "registration.type=point_to_plane",
                 "--set", "source.n_frames=3", "--set", "source.width=160",
                 "--set", "source.height=120", "-o", str(tmp_path / "r"), "-q"])
    assert code == 2
    err = capsys.readouterr().err
    assert "registration plugin 'point_to_plane' raised in register(): RuntimeError: kaboom" in err
    assert (tmp_path / "r" / "stats.json").exists()


def test_mapping_failure_is_said_and_the_odometry_kept(tmp_path, capsys, monkeypatch):
    """A bug in the mapper (worker thread) does not pass silently nor late: it surfaces on the frames after it, as
    one line naming the keyframe and its frame; the run exits 1, the traceback is in run.log, and trajectory.txt
    holds every tracked frame's odometry pose."""
    from slamkit.mapping.mapper import Mapper

    def boom(self, kf):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(Mapper, "_add_keyframe", boom)
    out = tmp_path / "r"
    code = main(["run", "--set", "source.type=synthetic", "--set", "source.n_frames=30", "--set", "source.width=160",
                 "--set", "source.height=120", "-o", str(out), "-q"])
    assert code == 1
    err = capsys.readouterr().err
    assert "slamkit: error: mapping keyframe 0 (frame 0): RuntimeError: kaboom (traceback in run.log)" in err
    assert "Traceback" not in err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] < 30  # stopped at the error, not at the end
    assert stats["mapping"] == {"error": "mapping keyframe 0 (frame 0): RuntimeError: kaboom (traceback in run.log)"}
    assert len(read_tum(out / "trajectory.txt")[0]) == stats["tracked"] >= 1
    log = (out / "run.log").read_text()
    assert "Traceback" in log and 'raise RuntimeError("kaboom")' in log and "slamkit-mapper" in log


def test_console_script_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "slamkit.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("slamkit ")


def test_sample_recording_is_the_default(tmp_path, capsys):
    sample = Path(__file__).parents[1] / "recordings" / "sample_room"
    if not sample.exists():
        pytest.fail("recordings/sample_room is missing; regenerate it with recordings/generate.sh")
    assert main(["run", "-o", str(tmp_path / "r"), "-q"]) == 0
    stats = json.loads((tmp_path / "r" / "stats.json").read_text())
    assert stats["lost"] == 0 and stats["evaluation"]["ate"]["rmse_m"] < 0.02


def test_bench_smoke_on_a_few_synthetic_frames(small_tum, capsys):
    """The benchmark runs (no timing asserted: numbers come from benchmark runs, not tests)."""
    fast = str(Path(__file__).parents[1] / "configs" / "fast.yaml")
    assert main(["bench", str(small_tum), "--set", "pipeline.max_frames=4", "-c", fast]) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("| synthetic_room")]
    assert len(lines) == 1 and "| fast |" in lines[0] and "failed" not in lines[0]
    header = next(ln for ln in out.splitlines() if ln.startswith("| recording"))
    assert header.rstrip(" |").endswith("| cores used | each core %")
    cores, each = (c.strip() for c in lines[0].strip("| \n").split("|")[-2:])
    import os

    assert float(cores) > 0 and len(each.split("/")) == os.cpu_count()  # (each core's share, whatever its value)
