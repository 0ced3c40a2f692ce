"""Reliability, case by case (docs/reliability.md lists them): the camera is never guessed silently, bad input is
a one-line error naming the culprit, damaged input costs only the damaged frames, and however a run ends its files
are whole. Then property tests: whatever a config value, a list, a camera file or a trajectory holds, a failure is
a SlamkitError of one line."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slamkit.cli import main
from slamkit.core.errors import ConfigError, DataError, OutputError, SlamkitError, SourceError
from slamkit.core.types import readable
from slamkit.testing import SMALL_SYNTHETIC, make_tum_folder

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("slamkit: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _sets(overrides) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


@pytest.fixture(scope="module")
def run_dir(small_tum, tmp_path_factory):
    out = tmp_path_factory.mktemp("rel") / "run"
    assert main(["run", str(small_tum), "-o", str(out), "-q"]) == 0
    return out


# -- 1. the camera ---------------------------------------------------------------------------------------
def test_a_guessed_camera_is_a_warning_and_recorded(tmp_path, capsys):
    folder = make_tum_folder(tmp_path / "rgbd_dataset_freiburg1_copy", ["source.width=640", "source.height=480",
                                                                         "source.n_frames=6"])
    (folder / "camera.yaml").unlink()  # the folder's name is all that says which camera
    out = tmp_path / "run"
    assert main(["run", str(folder), "-o", str(out), "-q"]) == 0
    captured = capsys.readouterr()
    assert "warning: the camera is a guess (the TUM freiburg1 calibration, guessed from the folder's name" in captured.err
    assert "camera: 640x480 fx 517.3" in captured.out and "depth model: rolling shutter" in captured.out
    stats = json.loads((out / "stats.json").read_text())
    assert stats["camera"]["guessed"] and stats["camera"]["fx"] == 517.3 and any("guess" in w for w in stats["warnings"])
    resolved = yaml.safe_load((out / "config.yaml").read_text())
    assert resolved["source"]["camera"]["fx"] == 517.3 and Path(resolved["source"]["path"]).is_absolute()


def test_a_guess_that_does_not_fit_is_an_error_naming_it(small_tum, tmp_path, capsys):
    folder = tmp_path / "unnamed"
    shutil.copytree(small_tum, folder)
    (folder / "camera.yaml").unlink()  # 320x240 images, and the ROS default camera is 640x480
    assert main(["run", str(folder), "-o", str(tmp_path / "run"), "-q"]) == 2
    line = _one_line_error(capsys)
    assert "the camera 640x480 (the ROS default camera, guessed" in line and "set source.camera" in line


def test_the_run_config_reproduces_the_run_from_any_folder(small_tum, tmp_path, monkeypatch):
    assert main(["run", str(small_tum), "-o", str(tmp_path / "a"), "-q"]) == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["run", "--config", str(tmp_path / "a" / "config.yaml"), "-o", "b", "-q"]) == 0
    assert (tmp_path / "a" / "trajectory.txt").read_bytes() == (elsewhere / "b" / "trajectory.txt").read_bytes()


@pytest.mark.parametrize("bad, says", [
    ({"fx": float("nan")}, "focal lengths"), ({"fy": -1.0}, "focal lengths"), ({"cx": 1e9}, "principal point"),
    ({"distortion": [0.1, 0.0, 0.0]}, "3 distortion coefficients"), ({"width": 0}, "image size"),
    ({"depth_scale": 0}, "depth_scale"), ({"fx": "abc"}, "must be numbers"),
    ({"fx": 1e-300}, "field of view"), ({"fy": 5e6}, "field of view"), ({"distortion": [1e308, 0, 0, 0, 0]}, "within +-1000"),
    ({"depth_noise": [0.0, 0.0, 0.0]}, "depth_noise"),
])
def test_camera_values_are_checked(small_tum, tmp_path, capsys, bad, says):
    folder = tmp_path / "cam"
    shutil.copytree(small_tum, folder)
    cam = yaml.safe_load((folder / "camera.yaml").read_text())
    (folder / "camera.yaml").write_text(yaml.safe_dump({**cam, **bad}))
    assert main(["run", str(folder), "-o", str(tmp_path / "run"), "-q"]) == 2
    line = _one_line_error(capsys)
    assert says in line and "camera.yaml" in line


def test_a_calibration_message_with_no_focal_length_is_refused(small_tum, tmp_path):
    from dataclasses import replace

    from slamkit.io.mcap_format import write_mcap
    from slamkit.session.session import Session

    frames = [replace(f, camera=replace(f.camera, fx=0.0, fy=0.0)) for f in Session.open(small_tum).frames(3)]
    out = tmp_path / "k0.mcap"
    write_mcap(frames, out)
    with pytest.raises(SourceError, match="focal lengths .* set source.camera"):
        list(Session.open(out).source().frames())


# -- 3. damaged input -------------------------------------------------------------------------------------
def test_a_png_that_claims_a_huge_image_is_refused_before_it_is_decoded(small_tum, tmp_path):
    import struct
    import zlib

    folder = tmp_path / "huge"
    shutil.copytree(small_tum, folder)
    victim = sorted((folder / "rgb").iterdir())[4]
    data = bytearray(victim.read_bytes())
    ihdr = struct.pack(">II", 20000, 20000) + bytes(data[24:29])
    data[16:29] = ihdr
    data[29:33] = struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))  # a valid header: only its size is a lie
    victim.write_bytes(bytes(data))
    out = tmp_path / "run"
    assert main(["run", str(folder), "-o", str(out), "-q"]) == 0
    lost = [r for r in json.loads((out / "stats.json").read_text())["per_frame"] if r["status"] == "lost"]
    assert [r["index"] for r in lost] == [4] and "is 20000x20000, the camera 320x240" in lost[0]["reason"]


def test_a_damaged_summary_loses_no_frame(tmp_path):
    from slamkit.io.mcap_format import write_mcap
    from slamkit.session.session import Session

    src = Session.open(None, overrides=[*SMALL_SYNTHETIC]).source()
    out = tmp_path / "room.mcap"
    write_mcap(src.frames(), out, src.ground_truth(), color_format="png")
    data = out.read_bytes()
    rng = np.random.default_rng(0)
    for k in range(10):  # single bytes flipped in the summary section at the end of the file
        bad = bytearray(data)
        pos = int(rng.integers(len(data) - 600, len(data) - 40))
        bad[pos] ^= 0xFF
        path = tmp_path / f"flip{k}.mcap"
        path.write_bytes(bytes(bad))
        try:
            frames = list(Session.open(path).source().frames())
        except SlamkitError as exc:  # a flip may break the one message it hits: then it says so in one line
            assert "\n" not in str(exc)
            continue
        assert len(frames) == 12, (k, pos, len(frames))


def test_a_recording_whose_depth_topic_is_not_found_is_an_error(small_tum, tmp_path, capsys):
    from slamkit.io.mcap_format import McapRecorder
    from slamkit.session.session import Session

    out = tmp_path / "renamed.mcap"
    rec = McapRecorder(out)
    write = rec._writer.write_message
    rec._writer.write_message = lambda topic, *a, **k: write("/camera/dpth" if topic == "/camera/depth" else topic, *a, **k)
    for f in Session.open(small_tum).frames(3):
        rec.write_frame(f)
    rec.close()
    assert main(["run", str(out), "-o", str(tmp_path / "run"), "-q"]) == 2
    assert "cannot tell the colour and depth topics apart" in _one_line_error(capsys)
    assert main(["run", str(out), "-o", str(tmp_path / "run2"), "-q", "--set", "source.depth_topic=/camera/dpth"]) == 0


def test_record_never_writes_over_its_input(small_tum, tmp_path, capsys):
    rec = tmp_path / "room.mcap"
    assert main(["record", str(small_tum), "--out", str(rec), "-q"]) == 0
    size = rec.stat().st_size
    assert main(["record", str(rec), "--out", str(rec), "-q"]) == 2
    assert "would write into the recording it reads" in _one_line_error(capsys)
    assert rec.stat().st_size == size
    assert main(["record", str(small_tum), "--out", str(small_tum / "x.mcap"), "-q"]) == 2
    assert "would write into the recording" in _one_line_error(capsys)
    assert main(["record", str(rec), "--out", "/nonexistent/x.mcap", "-q"]) == 2
    assert "the folder /nonexistent does not exist" in _one_line_error(capsys)


# -- 4. however a run ends ---------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_ends_a_run_like_ctrl_c_with_every_file_whole(tmp_path, sig):
    """SIGTERM, and SIGHUP (a dropped SSH session), end a run as Ctrl-C does."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "slamkit.cli", "run", "-q", "-o", str(out), *_sets([*SMALL_SYNTHETIC[:-1], "source.n_frames=2000"])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "trajectory.txt").exists():
        time.sleep(0.2)
    time.sleep(3)  # some frames tracked
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["interrupted"] and 0 < stats["frames"] < 2000
    for name in ("map.ply", "trajectory.txt", "trajectory_odometry.txt", "keyframes.g2o", "config.yaml"):
        assert (out / name).stat().st_size > 0, name
    assert len((out / "trajectory.txt").read_text().splitlines()) == stats["tracked"] + 1


@pytest.mark.slow
def test_a_closed_console_does_not_end_a_run(tmp_path):
    """`slamkit run ... | head -1`: the run goes on to its end and writes its outputs; exit 0, nothing said of it."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "slamkit.cli", "run", "-q", "-o", str(out), *_sets([*SMALL_SYNTHETIC, "source.n_frames=12"])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().startswith("slamkit ")
    proc.stdout.close()  # the reader goes away, as `head -1` does
    err = proc.stderr.read() if proc.stderr is not None else ""
    assert proc.wait(timeout=120) == 0 and "Traceback" not in err and "Broken" not in err, err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 12 and not stats["interrupted"]


def test_a_folder_another_run_writes_into_is_refused(tmp_path, capsys):
    from slamkit.session.outputs import RunOutputs

    out = tmp_path / "run"
    first = RunOutputs(out)
    first.prepare()  # a run holds the folder
    try:
        assert main(["run", *_sets([*SMALL_SYNTHETIC, "source.n_frames=3"]), "-q", "-o", str(out), "--overwrite"]) == 2
        err = capsys.readouterr().err
        assert f"output folder {out} is being written by another run (process {os.getpid()})" in err
    finally:
        first.release()
    assert main(["run", *_sets([*SMALL_SYNTHETIC, "source.n_frames=3"]), "-q", "-o", str(out), "--overwrite"]) == 0


def test_overwrite_never_deletes_the_runs_own_input(tmp_path, capsys, small_tum):
    folder = tmp_path / "d"
    folder.mkdir()
    assert main(["record", str(small_tum), "--out", str(folder / "run.mcap"), "-q"]) == 0
    data = (folder / "run.mcap").read_bytes()
    assert main(["run", str(folder / "run.mcap"), "-q", "-o", str(folder), "--overwrite"]) == 2
    assert "run.mcap is this run's input and has the name of a file a run writes" in capsys.readouterr().err
    assert (folder / "run.mcap").read_bytes() == data
    cfg = tmp_path / "c" / "config.yaml"  # a config file inside the output folder, under a run file's name
    cfg.parent.mkdir()
    cfg.write_text("pipeline:\n  progress: false\n")
    assert main(["run", str(small_tum), "-c", str(cfg), "-q", "-o", str(cfg.parent), "--overwrite"]) == 2
    assert cfg.read_text() == "pipeline:\n  progress: false\n"


def test_signals_wait_while_the_outputs_are_written(capsys):
    from slamkit.session.session import finishing

    with finishing():
        os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C: said, and otherwise waits
        os.kill(os.getpid(), signal.SIGTERM)
    assert "the outputs are being written" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_failed_write_keeps_the_previous_file_whole(tmp_path):
    from slamkit.io.files import replacing

    path = tmp_path / "stats.json"
    path.write_text('{"old": true}')
    with pytest.raises(OutputError, match="stats.json could not be written .* the previous file, if any, is kept"):
        with replacing(path) as tmp:
            tmp.write_text('{"new": ')
            raise OSError(28, "No space left on device")
    assert path.read_text() == '{"old": true}' and sorted(p.name for p in tmp_path.iterdir()) == ["stats.json"]


def test_a_full_disk_at_the_map_keeps_every_other_output_and_says_only_what_is_true(tmp_path, monkeypatch):
    """map.ply cannot be written (no space left): the optimized trajectory, the graph and the floor plan are still
    written, the run says that map.ply was not, and nothing says the trajectory is the odometry."""
    import errno

    import slamkit.session.outputs as outputs
    from slamkit.io.files import replacing
    from slamkit.io.trajectory import read_tum
    from slamkit.testing import run_synthetic

    def full(path, *args):
        with replacing(path):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs, "write_ply", full)
    out = tmp_path / "r"
    result = run_synthetic(out, ["source.n_frames=20"])
    stats = json.loads((out / "stats.json").read_text())
    mapping = stats["mapping"]
    assert mapping["not_written"] == ["map.ply"] and "error" not in mapping and mapping["graph_file"] == "keyframes.g2o"
    assert [w for w in stats["warnings"] if "map.ply" in w] == [
        f"{out / 'map.ply'} could not be written (No space left on device); the previous file, if any, is kept"]
    assert not (out / "map.ply").exists()
    assert all((out / name).stat().st_size > 0 for name in ("keyframes.g2o", "floorplan.png", "floorplan.pgm"))
    t, T = read_tum(out / "trajectory.txt")  # the optimized poses, the ones evaluated
    assert np.allclose(T, [p.T_world_cam for p in result.poses], atol=1e-6) and len(t) == result.tracked
    assert not any("odometry" in w for w in stats["warnings"])


def test_a_camera_that_stands_still_has_no_ate_and_the_run_says_why(tmp_path, capsys):
    out = tmp_path / "still"
    args = [*SMALL_SYNTHETIC, "source.translation_m=0", "source.rotation_deg=0"]
    assert main(["run", "-q", "-o", str(out), *_sets(args)]) == 0
    assert "no ATE: the trajectories cannot be aligned" in capsys.readouterr().out
    stats = json.loads((out / "stats.json").read_text())
    assert "cannot be aligned" in stats["evaluation"]["error"] and stats["tracked"] == 12
    still = tmp_path / "still.txt"
    still.write_text("".join(f"{1000 + i / 30:.6f} 1 2 3 0 0 0 1\n" for i in range(12)))
    assert main(["eval", str(out / "trajectory.txt"), str(still)]) == 2
    assert "a trajectory that stands still has no ATE" in _one_line_error(capsys)


# -- 5. output folders ------------------------------------------------------------------------------------
@pytest.mark.parametrize("where", ["file", "under_file", "proc", "sys", "read_only"])
def test_an_output_folder_that_cannot_be_one_is_a_one_line_error(tmp_path, capsys, monkeypatch, where):
    afile = tmp_path / "afile"
    afile.write_text("")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    if where == "read_only" and os.access(locked, os.W_OK):  # root writes anyway: the file system refuses instead
        write_text = Path.write_text

        def refuse(self: Path, *args, **kwargs):
            if self.parent.parent == locked:
                raise PermissionError(13, "Permission denied")
            return write_text(self, *args, **kwargs)
        monkeypatch.setattr(Path, "write_text", refuse)
    out = {"file": afile, "under_file": afile / "run", "proc": Path("/proc/slamkit-test"),
           "sys": Path("/sys/slamkit-test"), "read_only": locked / "run"}[where]
    assert main(["run", "-q", "-o", str(out)]) == 2
    assert str(out) in _one_line_error(capsys)


def test_a_folder_that_holds_a_run_is_replaced_only_when_asked(small_tum, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(small_tum), "-o", str(out), "-q"]) == 0
    (out / "map_segment7.ply").write_text("from an older run")
    assert main(["run", str(small_tum), "-o", str(out), "-q"]) == 2
    assert "holds a run already" in _one_line_error(capsys) and (out / "map_segment7.ply").exists()
    assert main(["run", str(small_tum), "-o", str(out), "-q", "--overwrite"]) == 0
    assert not (out / "map_segment7.ply").exists() and (out / "stats.json").exists()


def test_a_sink_writes_inside_the_run_folder_only(tmp_path, capsys):
    for name in ("../x.mcap", "/tmp/x.mcap"):
        assert main(["run", "-q", "-o", str(tmp_path / "run"), "--set", f"sinks=[{{type: mcap_output, file: {name}}}]"]) == 2
        assert "a sink writes inside the run folder only" in _one_line_error(capsys)


# -- 6. every other command -------------------------------------------------------------------------------
@pytest.mark.parametrize("args, says", [
    (["--scan-offset", "1e9"], "at most 1.0 s"), (["--scan-offset", "-0.1"], "must be positive"),
    (["--scan-offset", "10"], "at most 1.0 s"), (["--max-dt", "-1"], "association tolerance"),
    (["--offset", "nan"], "not a number"),
])
def test_eval_refuses_nonsense(run_dir, small_tum, capsys, args, says):
    assert main(["eval", str(run_dir / "trajectory.txt"), str(small_tum / "groundtruth.txt"), *args]) == 2
    assert says in _one_line_error(capsys)


def test_a_malformed_ground_truth_is_said(small_tum, tmp_path, capsys):
    folder = tmp_path / "badgt"
    shutil.copytree(small_tum, folder)
    with open(folder / "groundtruth.txt", "a") as fh:
        fh.write("1000.5 1 2 three 0 0 0 1\n")
    out = tmp_path / "run"
    assert main(["run", str(folder), "-o", str(out), "-q"]) == 0
    assert "warning: no ATE: the ground truth cannot be read" in capsys.readouterr().err
    assert "groundtruth.txt" in json.loads((out / "stats.json").read_text())["evaluation"]["error"]


@pytest.mark.parametrize("args, says", [
    (["--pixels", "0", "540,5000", "40,50"], "outside frame 0's 320x240 image"),
    (["--pixels", "abc", "1,2", "3,4"], "is not a frame index"),
    (["--area", "0,0", "100000,0", "100000,100000"], "outside the"),
    (["--length", "nan,0,0", "1,1,1"], "finite numbers"),
    (["--area", "1,1", "2,2"], "at least 3 corners"),
])
def test_measure_refuses_nonsense(run_dir, capsys, args, says):
    assert main(["measure", str(run_dir), *args]) == 2
    assert says in _one_line_error(capsys)


@pytest.mark.parametrize("study, says", [
    ("objects:\n  - {name: t, length_m: 0, a: {point: [0,0,0]}, b: {point: [1,0,0]}}\n", "must be a positive number"),
    ("objects:\n  - {name: t, length_m: 1, a: {frame: abc, pixel: [1,2]}, b: {point: [1,0,0]}}\n", "not a frame index"),
    ("objects:\n  - {name: t, length_m: 1, a: {frame: 3, pixel: [1]}, b: {point: [1,0,0]}}\n", "expected 2 numbers"),
    ("objects:\n  - {name: t, area_m2: 2, polygon_px: [[1, 1], [2]]}\n", "expected 2 numbers"),
    ("objects: 3\n", "expected 'objects:'"),
])
def test_a_malformed_study_file_is_a_one_line_error(run_dir, tmp_path, capsys, study, says):
    path = tmp_path / "study.yaml"
    path.write_text(study)
    assert main(["measure", str(run_dir), "--study", str(path)]) == 2
    assert says in _one_line_error(capsys)


@pytest.mark.parametrize("args, says", [
    (["--set", "registration.schedule=[.nan]"], "finite number"),
    (["--set", "pipeline.max_rmse_m=.inf"], "finite number"),
    (["--set", "source.start=1000"], "past the end"),
])
def test_config_values_that_cannot_be_are_refused(small_tum, tmp_path, capsys, args, says):
    assert main(["run", str(small_tum), "-o", str(tmp_path / "run"), "-q", *args]) == 2
    assert says in _one_line_error(capsys)


def test_a_config_that_is_not_text_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_bytes(b"\xff\xfe\x00registration: {}")
    assert main(["run", "-q", "--config", str(path), "-o", str(tmp_path / "run")]) == 2
    assert "is not UTF-8 text" in _one_line_error(capsys)


# -- 7. properties: whatever the input, a failure is one line ---------------------------------------------
def _one_line(exc: BaseException) -> None:
    assert isinstance(exc, SlamkitError), repr(exc)
    assert "\n" not in str(exc) and str(exc), repr(exc)


KEYS = ["registration.voxel_m", "registration.max_iterations", "registration.type", "features.max_features",
        "features.type", "pipeline.min_inliers", "pipeline.max_rmse_m", "mapping.local_edges", "preprocess.0.max_m",
        "source.camera", "backend.robust", "keyframes.rotation_deg", "registration", "loop_closure", "nosuch.key",
        "registration.schedule", "mapping.hot_keyframes"]
VALUES = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                   st.booleans(), st.none(), st.lists(st.floats(allow_nan=True), max_size=3),
                   st.dictionaries(st.sampled_from(["type", "x", "voxel_m"]), st.text(max_size=5), max_size=2))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(KEYS), VALUES), min_size=1, max_size=3))
def test_any_override_resolves_or_is_a_one_line_config_error(overrides):
    from slamkit.testing import resolve

    texts = [f"{key}={json.dumps(value)}" for key, value in overrides]
    try:
        resolve(["source.type=synthetic", *texts])
    except ConfigError as exc:
        _one_line(exc)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rgb=st.text(max_size=200), depth=st.text(max_size=200))
def test_any_tum_list_opens_or_is_a_one_line_source_error(small_tum, tmp_path_factory, rgb, depth):
    from slamkit.session.session import Session

    folder = tmp_path_factory.mktemp("lists")
    for name in ("rgb", "depth", "camera.yaml"):
        src = small_tum / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, folder / name)
    (folder / "rgb.txt").write_text(rgb)
    (folder / "depth.txt").write_text(depth)
    try:
        source = Session.open(folder).source()
        frames = list(source.frames())
        assert all(hasattr(f, "index") for f in frames)
    except SlamkitError as exc:
        _one_line(exc)


CAMERA_KEYS = ["width", "height", "fx", "fy", "cx", "cy", "distortion", "depth_scale", "depth_readout_s",
               "disparity_gradient", "unknown"]


@settings(max_examples=120, deadline=None)
@given(st.dictionaries(st.sampled_from(CAMERA_KEYS), VALUES, max_size=10))
def test_any_camera_mapping_is_a_camera_or_a_one_line_config_error(data):
    from slamkit.core.camera import camera_from_dict, check_camera

    try:
        check_camera(camera_from_dict(data, "camera file x.yaml"), "again")
    except ConfigError as exc:
        _one_line(exc)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(st.one_of(st.floats(allow_nan=True), st.text(max_size=4)), max_size=9), max_size=8))
def test_any_trajectory_file_reads_or_is_a_one_line_data_error(tmp_path_factory, rows):
    from slamkit.core.evaluation import evaluate
    from slamkit.io.trajectory import read_tum

    path = tmp_path_factory.mktemp("traj") / "t.txt"
    path.write_text("\n".join(" ".join(map(str, r)) for r in rows))
    try:
        t, T = read_tum(path)
        evaluate(t, T, t, T)
    except DataError as exc:
        _one_line(exc)


@settings(max_examples=80, deadline=None)
@given(st.text(max_size=20), st.integers(1, 3))
def test_any_measure_point_parses_or_is_a_one_line_data_error(text, n):
    from slamkit.tools.measure import parse_point

    try:
        assert np.all(np.isfinite(parse_point(text, n, "point")))
    except DataError as exc:
        _one_line(exc)


@pytest.fixture(scope="module")
def apart_recording(small_tum, tmp_path_factory) -> tuple[bytes, list[float]]:
    """An MCAP recording (PNG colour) of a folder whose depth is stamped 12 ms after its colour, as a Kinect's."""
    from slamkit.session.session import Session

    folder = tmp_path_factory.mktemp("apart") / "room"
    shutil.copytree(small_tum, folder)
    rows = [line.split() for line in (folder / "depth.txt").read_text().splitlines() if not line.startswith("#")]
    (folder / "depth.txt").write_text("".join(f"{float(t) + 0.012:.6f} {name}\n" for t, name in rows))
    out = folder.parent / "room.mcap"
    assert main(["record", str(folder), "--out", str(out), "--color-format", "png", "-q"]) == 0
    stamps = [f.timestamp for f in Session.open(out).frames()]
    assert len(stamps) == 12
    return out.read_bytes(), stamps


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(op=st.sampled_from(["cut", "flip", "zero"]), where=st.floats(0.0, 1.0), length=st.integers(1, 64))
def test_any_damaged_recording_gives_its_whole_frames_or_a_one_line_source_error(
        apart_recording, tmp_path_factory, op, where, length):
    from slamkit.session.session import Session

    data, stamps = apart_recording
    pos = int(where * (len(data) - 1))
    bad = bytearray(data[:pos] if op == "cut" else data)
    if op == "flip":
        bad[pos] ^= 0xFF
    elif op == "zero":
        bad[pos:pos + length] = bytes(len(bad[pos:pos + length]))
    path = tmp_path_factory.mktemp("mutant") / "room.mcap"
    path.write_bytes(bytes(bad))
    try:
        frames = list(readable(Session.open(path).source().frames()))
    except SlamkitError as exc:
        _one_line(exc)
        return
    # what comes back is frames of the recording, at their own stamps, with images of the camera's size
    assert {round(f.timestamp, 6) for f in frames} <= {round(t, 6) for t in stamps}
    assert all(f.color.shape[:2] == f.depth_m.shape == (240, 320) for f in frames)


def test_a_zero_byte_image_is_a_lost_frame_and_the_rest_is_read(small_tum, tmp_path):
    import shutil

    broken = tmp_path / "zero"
    shutil.copytree(small_tum, broken)
    victim = sorted((broken / "rgb").iterdir())[3]
    victim.write_bytes(b"")
    out = tmp_path / "run"
    assert main(["run", str(broken), "-q", "-o", str(out)]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 12 and stats["lost_frames"] == [3]
    assert "empty file" in stats["per_frame"][3]["reason"] and stats["tracked"] == 11


@pytest.mark.parametrize("text, says", [
    ("a: &a [1, 1, 1, 1, 1, 1, 1, 1]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\npreprocess: [*b, *b, *b, *b, *b]\n",
     "aliases (*name) are not allowed"),
    ("pipeline: " + "[" * 200 + "]" * 200 + "\n", "nested deeper than 32 levels"),
])
def test_yaml_that_would_take_unbounded_memory_or_depth_is_one_line(tmp_path, capsys, text, says):
    cfg = tmp_path / "bomb.yaml"
    cfg.write_text(text)
    assert main(["run", "-c", str(cfg), "-q", "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert says in err and str(cfg) in err and "Traceback" not in err


def test_a_device_or_a_huge_file_is_not_read_as_a_config(tmp_path, capsys):
    assert main(["run", "-c", "/dev/zero", "-q", "-o", str(tmp_path / "r")]) == 2
    assert "/dev/zero is not a regular file" in capsys.readouterr().err
    big = tmp_path / "big.yaml"
    with big.open("wb") as fh:
        fh.truncate(17 * 2**20)  # sparse: no disk taken
    assert main(["run", "-c", str(big), "-q", "-o", str(tmp_path / "r2")]) == 2
    assert "is 17 MiB" in capsys.readouterr().err
    assert main(["run", "--set", "source.camera=[&a [1, 2], *a]", "-q", "-o", str(tmp_path / "r3")]) == 2
    assert "--set source.camera: aliases (*name) are not allowed" in capsys.readouterr().err


@pytest.mark.parametrize("x", ["1e308", "1e200"])
def test_ground_truth_beyond_any_room_is_said_and_the_run_kept(small_tum, tmp_path, capsys, x):
    import shutil

    rec = tmp_path / "gt"
    shutil.copytree(small_tum, rec)
    lines = (rec / "groundtruth.txt").read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if not line.startswith("#")) + 2
    parts = lines[i].split()
    lines[i] = " ".join([parts[0], x, *parts[2:]])
    (rec / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "run"
    assert main(["run", str(rec), "-q", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "no ATE: the ground truth cannot be read" in err and "not a camera pose" in err and "Traceback" not in err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["tracked"] == 12 and "ate" not in (stats["evaluation"] or {})
    assert main(["eval", str(out / "trajectory.txt"), str(rec / "groundtruth.txt"), "--json"]) == 2


@pytest.mark.parametrize("name", ["/etc/passwd", "../outside.png", "rgb/../../outside.png"])
def test_a_tum_list_cannot_name_a_file_outside_its_folder(small_tum, tmp_path, name):
    from slamkit.session.session import Session

    folder = tmp_path / "rec"
    shutil.copytree(small_tum, folder)
    (tmp_path / "outside.png").write_bytes((folder / "rgb" / sorted(p.name for p in (folder / "rgb").iterdir())[0]).read_bytes())
    lines = (folder / "rgb.txt").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line and not line.startswith("#"))
    lines[first] = f"{lines[first].split()[0]} {name}"
    (folder / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(SlamkitError, match=r"rgb.txt:\d+: .* is not a file inside the recording's folder") as exc:
        Session.open(folder).source()
    _one_line(exc.value)


def test_a_ground_truth_pose_with_a_zero_quaternion_is_left_out_with_a_warning(small_tum, tmp_path):
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    from slamkit.io.mcap_format import GT_TOPIC, McapRecorder, _ns, _stamp
    from slamkit.session.session import Session

    src = Session.open(small_tum).source()
    gt = src.ground_truth()
    rec = McapRecorder(tmp_path / "q0.mcap")
    rec.write_ground_truth(gt[:5])
    bad = FrameTransform(parent_frame_id="world", child_frame_id="camera_gt")  # rotation all zeros
    _stamp(bad.timestamp, gt[5].timestamp)
    rec._writer.write_message(GT_TOPIC, bad, log_time=_ns(gt[5].timestamp), publish_time=_ns(gt[5].timestamp))
    rec.write_ground_truth(gt[6:])
    for f in src.frames():
        rec.write_frame(f)
    rec.close()
    mcap = Session.open(tmp_path / "q0.mcap").source()
    assert len(mcap.ground_truth()) == len(gt) - 1
    assert "zero or non-finite rotation" in " ".join(mcap.warnings)
    assert main(["run", str(tmp_path / "q0.mcap"), "-o", str(tmp_path / "run"), "-q"]) == 0


@pytest.mark.parametrize("board", ["0x0", "1x6", "9x-6", "charuco:2x2", "abc"])
def test_a_board_that_cannot_be_one_is_a_line(tmp_path, capsys, board):
    img = tmp_path / "b.png"
    import cv2
    import numpy as np

    cv2.imwrite(str(img), np.zeros((48, 64), np.uint8))
    rc = main(["calibrate", "intrinsics", str(img), "--board", board, "--square", "0.025", "--marker", "0.02",
               "--out", str(tmp_path / "cam.yaml")])
    assert rc == 2
    assert "--board" in _one_line_error(capsys)


@pytest.mark.slow
def test_a_run_under_a_memory_limit_completes(tmp_path):
    """Under a 1.1 GB address-space limit OpenBLAS's thread pool made it exit the process mid-run with nothing
    written (it calls exit, not a Python error); slamkit starts it with one thread and the run completes."""
    import resource
    import subprocess
    import sys

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (1_100_000_000, 1_100_000_000))

    env = {k: v for k, v in __import__("os").environ.items() if k != "OPENBLAS_NUM_THREADS"}
    done = subprocess.run([sys.executable, "-m", "slamkit.cli", "run", "-o", str(tmp_path / "run"), "-q"],
                          preexec_fn=limit, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((tmp_path / "run" / "stats.json").read_text())["tracked"] == 20
