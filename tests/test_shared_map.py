"""One map shared by robots (``slamkit serve --map``), with a fake Zenoh session (no network): one robot's stream
gives what ``slamkit run --map`` gives on the same frames; two robots that stream two recordings of one room end
with one graph in one file, the second relocalized in what the first mapped, its poses in the first one's frame."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import RecordingView
from test_server_unit import FakeZenoh, _until

import slamkit
from slamkit.cli import main
from slamkit.core.evaluation import ate_in_frame, evaluate
from slamkit.io.trajectory import read_tum
from slamkit.network.server import Server
from slamkit.network.wire import camera_message, encode_frame
from slamkit.session.shared import SharedMap
from slamkit.view.live import LiveView


@pytest.fixture(scope="module")
def room(room_recordings: dict[str, Path]) -> dict[str, Path]:
    """Two recordings of one synthetic room in its frame: a loop around it, and a sweep from elsewhere."""
    return room_recordings


def _frames(folder: Path) -> list[Any]:
    return list(slamkit.Session.open(folder).frames(depth_model=False))


def _stream(z: FakeZenoh, server: Server, name: str, frames: list[Any], start: int = 0, stop: int | None = None) -> None:
    """Send ``frames[start:stop]`` as robot ``name``'s stream s1, a few ahead of the server (its queue drops the
    oldest of a flood), and wait until the server has them."""
    if start == 0:
        z.send(name, "camera", camera_message("s1", frames[0].camera, f"the {name} test"))
    stop = len(frames) if stop is None else stop
    for seq in range(start, stop):
        z.send(name, "frame", encode_frame(frames[seq], "s1", seq, time.time(), keep=True))
        assert _until(lambda seq=seq: _done(server, name) >= seq - 3, 60)
    assert _until(lambda: _done(server, name) >= stop, 60)


def _done(server: Server, name: str) -> int:
    robot = server.robots.get(name)
    return robot.current.counts.frames if robot is not None and robot.current is not None else 0


def _end(z: FakeZenoh, name: str, last: int, lines: list[str]) -> None:
    """End robot ``name``'s stream after frame ``last``; its run finishes (not on an error)."""
    z.send(name, "end", f'{{"stream": "s1", "last": {last}}}'.encode())
    assert _until(lambda: any(line.startswith(f"{name}: run finished") for line in lines), 60), lines
    assert not any("error" in line for line in lines), lines


@pytest.mark.parametrize("overrides", [[], ["bundle_adjustment.type=gtsam"]], ids=["graph", "bundle_adjustment"])
def test_one_robot_in_a_shared_map_is_a_run_with_that_map(room: dict[str, Path], tmp_path: Path,
                                                          overrides: list[str]) -> None:
    config = slamkit.Session.open(room["loop"], overrides=overrides).config
    plain = slamkit.run(room["loop"], output=tmp_path / "plain", map=tmp_path / "plain.map", overrides=overrides)
    z = FakeZenoh()
    lines: list[str] = []
    server = Server(z, config, tmp_path / "srv", log=lines.append,
                    map=SharedMap(config, tmp_path / "shared.map", tmp_path / "srv" / "map"))
    try:
        frames = _frames(room["loop"])
        _stream(z, server, "r1", frames)
        _end(z, "r1", len(frames) - 1, lines)
    finally:
        server.close()
    t0, T0 = read_tum(tmp_path / "plain" / "trajectory.txt")
    t1, T1 = read_tum(tmp_path / "srv" / "map" / "trajectory_r1.txt")  # at the final poses, as the plain run's
    assert np.array_equal(t0, t1) and np.abs(T0 - T1).max() < 1e-6
    with slamkit.Map.open(tmp_path / "plain.map") as a, slamkit.Map.open(tmp_path / "shared.map") as b:
        pa, pb = a.file.poses(), b.file.poses()
        assert len(pa) == len(pb) == plain.stats["mapping"]["keyframes"]
        assert max(np.abs(x[2] - y[2]).max() for x, y in zip(pa, pb)) < 1e-6
        assert b.info().sessions[0].source.startswith("robot r1")
        assert (b.info().landmarks, b.info().observations) == (a.info().landmarks, a.info().observations)
        assert (a.info().landmarks > 0) == bool(overrides)
    for name in ("map.ply", "keyframes.g2o", "floorplan.pgm", "stats.json"):
        assert (tmp_path / "srv" / "map" / name).exists(), name


def test_two_robots_end_with_one_map_in_one_frame(room: dict[str, Path], tmp_path: Path) -> None:
    config = slamkit.Session.open(room["loop"]).config
    z = FakeZenoh()
    lines: list[str] = []
    path = tmp_path / "room.map"
    views = {"r1": RecordingView(), "r2": RecordingView()}
    server = Server(z, config, tmp_path / "srv", log=lines.append, map=SharedMap(config, path, tmp_path / "srv" / "map"),
                    make_view=lambda name: LiveView(views[name]))
    loop, sweep = _frames(room["loop"]), _frames(room["sweep"])
    try:
        _stream(z, server, "r1", loop, 0, 30)  # r1 maps half the room, then both stream at once
        for i in range(0, len(sweep), 10):
            _stream(z, server, "r2", sweep, i, i + 10)
            _stream(z, server, "r1", loop, 30 + i, 40 + i)
        _end(z, "r2", len(sweep) - 1, lines)
        _end(z, "r1", len(loop) - 1, lines)
    finally:
        server.close()
    assert any(line.startswith("map: ") and str(path) in line for line in lines), lines
    r2 = json.loads((tmp_path / "srv" / "r2" / "stats.json").read_text())
    assert r2["map"]["localized"] == r2["frames"] == len(sweep)  # found in what r1 had mapped, from its first frame
    # r2's poses are in r1's frame (the map's): r1's alignment to the ground truth places them, not aligned again
    gt = slamkit.Session.open(room["loop"]).source().ground_truth()
    t_gt, T_gt = np.array([p.timestamp for p in gt]), np.array([p.T_world_cam for p in gt])
    t1, T1 = read_tum(tmp_path / "srv" / "map" / "trajectory_r1.txt")
    T_gt_map = np.array(evaluate(t1, T1, t_gt, T_gt)["T_gt_est"])
    gt2 = slamkit.Session.open(room["sweep"]).source().ground_truth()
    t2, T2 = read_tum(tmp_path / "srv" / "map" / "trajectory_r2.txt")
    assert len(t2) == len(sweep)
    ate = ate_in_frame(t2, T2, np.array([p.timestamp for p in gt2]), np.array([p.T_world_cam for p in gt2]), T_gt_map)
    assert ate.rmse_m < 0.01
    with slamkit.Map.open(path) as m:
        info = m.info()
        assert [s.source.split(":")[0] for s in info.sessions] == ["robot r1", "robot r2"]
        assert all(s.finished for s in info.sessions)
        first = {k.kf_id for k in m.file.keyframes(info.sessions[0].id, images=False)}
        second = {k.kf_id for k in m.file.keyframes(info.sessions[1].id, images=False)}
        assert first and second and first.isdisjoint(second) and len(first | second) == info.keyframes
        # one graph: an edge measured between the two robots' keyframes
        assert any((e.a in first) != (e.b in first) and e.kind != "segment" for e in m.file.edges())
    # each robot's live view drew every keyframe of the graph it showed, the other robot's with their points too
    for name, theirs in (("r1", second), ("r2", first)):
        shown = set().union(*views[name].graphs)
        assert shown & theirs and shown <= views[name].keyframes, name


def test_serve_map_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--localize", "-o", str(tmp_path / "s")]) == 2
    assert "--localize needs a map file" in capsys.readouterr().err
    bad = tmp_path / "bad.map"
    bad.write_bytes(b"not a map at all, just bytes")
    assert main(["serve", "--map", str(bad), "-o", str(tmp_path / "s"), "--duration", "1"]) != 0
    err = capsys.readouterr().err
    assert "is not a slamkit map" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
