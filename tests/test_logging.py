"""Logging and errors that surface where they happen: run.log in every run folder, one console line naming the
plugin, the method and the frame, tracebacks in the log, threads that end with their run."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading

import pytest

import slamkit
from slamkit.cli import main
from slamkit.io.trajectory import read_tum

SMALL = ["source.type=synthetic", "source.width=160", "source.height=120"]


def _sets(*overrides: str) -> list[str]:
    return [a for o in (*SMALL, *overrides) for a in ("--set", o)]


def test_every_run_folder_has_a_run_log(tmp_path, capsys, small_tum):
    out = tmp_path / "r"
    assert main(["run", str(small_tum), "-o", str(out), "-q"]) == 0
    log = (out / "run.log").read_text()
    assert " INFO    MainThread slamkit.session.run: camera: 320x240" in log
    assert "12 frames: 12 tracked" in log  # the summary the command printed
    printed = capsys.readouterr().out
    assert printed.count("camera: 320x240") == 1  # said once on the console


def test_a_plugin_error_names_plugin_method_and_frame(tmp_path, capsys, monkeypatch):
    from slamkit_plugins.features.opencv_features import OpenCVFeatures

    original = OpenCVFeatures.extract

    def extract(self, frame):
        if frame.index == 5:
            raise ValueError("descriptor buffer\nsecond line")
        return original(self, frame)

    monkeypatch.setattr(OpenCVFeatures, "extract", extract)
    out = tmp_path / "r"
    code = main(["run", *_sets("source.n_frames=10", "pipeline.flow_tracking=false"), "-o", str(out), "-q"])
    assert code == 2
    err = capsys.readouterr().err
    line = [x for x in err.splitlines() if x.startswith("slamkit: error:")]
    assert len(line) == 1 and line[0].startswith("slamkit: error: frame 5 (t=1000.166667): ")
    assert line[0].endswith(": features plugin 'sift' raised in extract(): ValueError: descriptor buffer")
    assert "Traceback" not in err
    log = (out / "run.log").read_text()
    assert "Traceback" in log and 'raise ValueError("descriptor buffer' in log
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 5 and stats["error"].startswith("frame 5")
    assert len(read_tum(out / "trajectory.txt")[0]) == 5  # the frames before it are kept


def test_a_source_that_raises_is_named_with_the_frame_it_stopped_after(tmp_path, capsys, monkeypatch):
    from slamkit_plugins.sources.synthetic import SyntheticSource

    original = SyntheticSource.frames

    def frames(self):
        for f in original(self):
            if f.index == 3:
                raise OSError("device unplugged")
            yield f

    monkeypatch.setattr(SyntheticSource, "frames", frames)
    out = tmp_path / "r"
    assert main(["run", *_sets("source.n_frames=6"), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "source plugin 'synthetic' raised in frames() after frame 2: OSError: device unplugged" in err
    assert len(read_tum(out / "trajectory.txt")[0]) == 3
    assert "OSError: device unplugged" in (out / "run.log").read_text()


def test_console_level(tmp_path, capsys, small_tum):
    assert main(["--log-level", "warning", "run", str(small_tum), "-o", str(tmp_path / "a"), "-q"]) == 0
    assert "camera:" not in capsys.readouterr().out
    assert main(["run", "-v", *_sets("source.n_frames=3"), "-o", str(tmp_path / "b"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "debug: slamkit.mapping.mapper: keyframe 0 (frame 0) mapped in" in err
    assert "keyframe 0 (frame 0) mapped in" not in (tmp_path / "a" / "run.log").read_text()  # INFO there by default


def test_no_thread_outlives_its_run(tmp_path):
    before = {t.ident for t in threading.enumerate()}
    slamkit.Session.open(None, overrides=[*SMALL, "source.n_frames=8"]).run(tmp_path / "r", progress=False)
    left = [t.name for t in threading.enumerate() if t.ident not in before]
    assert left == []


def test_concurrent_runs_keep_their_own_logs(tmp_path, caplog):
    """Two runs in one process (as slamkit serve has one per robot): each run.log holds its own run's records,
    those of its reader and mapper threads included."""
    caplog.set_level(logging.DEBUG, logger="slamkit")  # the mapper's keyframe records
    errors: list[BaseException] = []

    def one(width: int) -> None:
        try:
            overrides = ["source.type=synthetic", f"source.width={width}", f"source.height={width * 3 // 4}",
                         "source.n_frames=12"]
            slamkit.Session.open(None, overrides=overrides).run(tmp_path / str(width))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(w,)) for w in (160, 200)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for width, other in ((160, 200), (200, 160)):
        log = (tmp_path / str(width) / "run.log").read_text()
        assert "keyframe 0 (frame 0) mapped" in log and "slamkit-mapper" in log  # the mapper thread's records
        assert str(tmp_path / str(width)) in log and str(tmp_path / str(other)) not in log


@pytest.mark.slow
def test_the_python_api_says_its_warnings(tmp_path, small_tum):
    """Without any logging set up, a run's warnings still reach stderr (as Python's last-resort handler would)."""
    import shutil

    rec = tmp_path / "rgbd_dataset_freiburg1_desk"  # no camera.yaml: the camera is a guess from the name
    shutil.copytree(small_tum, rec)
    (rec / "camera.yaml").unlink()
    code = f"import slamkit; slamkit.run({str(rec)!r}, output={str(tmp_path / 'r')!r})"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "warning: the camera is a guess" in proc.stderr
    assert "warning: the camera is a guess" in (tmp_path / "r" / "run.log").read_text()
