"""The Python API as docs/guide/python.md shows it: a run in a few lines, a session's frames and registrar, and a
run fed frame by frame (the way a network server feeds one)."""

from __future__ import annotations

import json

import numpy as np

import slamkit
from slamkit.core.geometry import se3_inverse
from slamkit.io.trajectory import read_tum
from slamkit.plugin import PluginConfig, Sink


def test_a_recording_runs_in_a_few_lines(tmp_path, small_tum):
    result = slamkit.run(slamkit.open_recording(small_tum), overrides=["registration.type=irls"], output=tmp_path / "run")
    assert result.output_dir == tmp_path / "run" and result.lost == 0
    assert len(result.poses) == result.tracked == 12
    t, T = read_tum(tmp_path / "run" / "trajectory.txt")  # the poses are the optimized trajectory
    np.testing.assert_allclose(t, [p.timestamp for p in result.poses], atol=1e-6)
    np.testing.assert_allclose(T, [p.T_world_cam for p in result.poses], atol=1e-6)
    on_disk = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert on_disk["per_frame"] == json.loads(json.dumps(result.stats["per_frame"]))
    assert result.evaluation is not None and result.evaluation["ate"]["rmse_m"] < 0.02
    assert "type: irls" in (tmp_path / "run" / "config.yaml").read_text()


def test_a_session_reads_frames_and_registers_them(small_tum):
    session = slamkit.Session.open(small_tum)
    a, b = session.frames_by_index([0, 3])
    registrar = session.registrar()
    outcome = registrar.register(registrar.observe(b), registrar.observe(a), np.eye(4))
    assert outcome.success and outcome.method == "icp" and (outcome.n_inliers or 0) >= 12
    gt = {round(p.timestamp, 6): p.T_world_cam for p in session.source().ground_truth() or []}
    T_true = se3_inverse(gt[round(a.timestamp, 6)]) @ gt[round(b.timestamp, 6)]
    assert outcome.T is not None and np.linalg.norm(outcome.T[:3, 3] - T_true[:3, 3]) < 0.01
    record = outcome.to_record()
    assert record["method"] == "icp" and record["icp"]["converged"] and "n_matches" in record


def test_a_run_fed_frame_by_frame_gives_the_run_over_the_source(tmp_path, small_tum):
    # the run over the source is pipelined (decoding and preprocessing in the reader thread, optical flow beside ICP
    # preparation), the fed run is not: a filter that changes what it is given again (bilateral) shows a frame
    # preprocessed twice or not at all
    session = slamkit.Session.open(small_tum, overrides=["preprocess=[{type: depth_range}, {type: bilateral}]"])
    run = session.start(tmp_path / "fed")
    source = session.source()
    for frame in source.frames():
        run.process(frame)
    fed = run.finish()  # scored against the recording's ground truth without being handed it
    whole = session.run(tmp_path / "whole", progress=False)
    assert fed.tracked == whole.tracked == 12
    assert sum("n_tracked" in r for r in whole.stats["per_frame"]) >= 6  # frames were followed by optical flow
    assert (tmp_path / "fed" / "trajectory.txt").read_text() == (tmp_path / "whole" / "trajectory.txt").read_text()
    assert fed.evaluation is not None and whole.evaluation is not None
    assert abs(fed.evaluation["ate"]["rmse_m"] - whole.evaluation["ate"]["rmse_m"]) < 1e-9


def test_what_a_script_must_know_is_a_python_warning(tmp_path, monkeypatch, small_tum):
    import pytest

    monkeypatch.chdir(tmp_path)
    with pytest.warns(slamkit.RunWarning, match=r"no output= given: the run was written to runs[/\\]") as told:
        result = slamkit.run(small_tum)
    assert [p.name for p in (tmp_path / "runs").iterdir()] == [result.output_dir.name]
    assert len(told) == 1 + len(result.warnings)


class _SlowSink(Sink[PluginConfig]):
    """Takes 30 ms a frame (more than tracking the small recording) and fails at ``fail_at`` (None: never)."""

    name = "slow_test_sink"

    def __init__(self, fail_at: int | None = None) -> None:
        super().__init__()
        self.fail_at, self.written, self.threads = fail_at, [], set()

    def write(self, frame, T_world_cam, record) -> None:  # type: ignore[no-untyped-def]
        import threading
        import time

        self.threads.add(threading.current_thread().name)
        if frame.index == self.fail_at:
            raise OSError("the sink's disk is gone")
        time.sleep(0.03)
        self.written.append(frame.index)


def test_a_slow_sink_writes_in_its_own_thread_and_gets_every_frame_in_order(tmp_path, small_tum):
    from slamkit.session.run import SinkObserver

    sink = _SlowSink()
    result = slamkit.Session.open(small_tum).run(tmp_path / "run", progress=False, observers=[SinkObserver(sink)])
    assert sink.written == list(range(12)) and result.tracked == 12
    assert sink.threads == {"slamkit-sink-_SlowSink"}  # not the tracking thread


def test_a_sink_that_fails_in_its_thread_ends_the_run_naming_it_and_the_frame(tmp_path, small_tum):
    import pytest

    from slamkit.session.run import SinkObserver

    sink = _SlowSink(fail_at=3)
    with pytest.raises(slamkit.PluginError, match=r"frame 3 \(t=.*sinks plugin 'slow_test_sink' raised in write\(\): "
                                                  r"OSError: the sink's disk is gone"):
        slamkit.Session.open(small_tum).run(tmp_path / "run", progress=False, observers=[SinkObserver(sink)])
    assert sink.written == [0, 1, 2]
    assert (tmp_path / "run" / "trajectory.txt").stat().st_size > 0  # what was computed is kept


class _SlowObserver:
    """A run observer that takes 0.2 s a frame in the tracking thread (six of the recording's frame periods)."""

    def on_start(self, run, ground_truth) -> None:  # type: ignore[no-untyped-def]
        pass

    def on_frame(self, run, result) -> None:  # type: ignore[no-untyped-def]
        import time

        time.sleep(0.2)

    def on_graph(self, poses, edges) -> None:  # type: ignore[no-untyped-def]
        pass

    def on_finish(self, run, mapped) -> None:  # type: ignore[no-untyped-def]
        pass


def test_a_recording_played_as_a_live_sensor_drops_what_the_run_cannot_keep_up_with(tmp_path, small_tum):
    session = slamkit.Session.open(small_tum, overrides=["pipeline.playback_rate=1"])
    result = session.run(tmp_path / "run", progress=False, observers=[_SlowObserver()])
    indices = [r["index"] for r in result.stats["per_frame"]]
    assert result.dropped == result.stats["dropped_frames"] == 12 - len(indices) >= 6  # a frame every 0.2 s of 0.37
    assert indices == sorted(indices) and indices[0] == 0
    # every frame, as fast as it goes, without the rate
    assert slamkit.Session.open(small_tum).run(tmp_path / "all", progress=False).dropped == 0
