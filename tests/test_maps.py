"""Maps that last: a map file made by a run, reopened by a second session that relocalizes in it (and extends it, or
only localizes), a kidnapped camera found again in it, and files that are damaged, foreign, newer or cut short by a
killed run."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fakes import RecordingView
from plyfile import PlyData

import slamkit
from slamkit.cli import main
from slamkit.io.mapfile import SCHEMA_VERSION
from slamkit.io.trajectory import read_tum
from slamkit.testing import make_tum_folder


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> dict[str, Path]:
    """One synthetic room, three recordings in its frame: a loop around it, a sweep from elsewhere, and the loop
    with a third of it cut out of the middle (the camera jumps: kidnapped), and a map made from the loop."""
    base = tmp_path_factory.mktemp("room")
    loop = make_tum_folder(base / "loop", ["source.path=loop", "source.n_frames=90"])
    sweep = make_tum_folder(base / "sweep", ["source.path=sweep", "source.n_frames=40"])
    kidnapped = base / "kidnapped"
    shutil.copytree(loop, kidnapped)
    for name in ("rgb.txt", "depth.txt"):
        lines = (kidnapped / name).read_text().splitlines(True)
        head = [x for x in lines if x.startswith("#")]
        body = [x for x in lines if not x.startswith("#")]
        (kidnapped / name).write_text("".join(head + body[:30] + body[60:]))
    made = slamkit.run(loop, output=base / "mapping", map=base / "room.map")
    assert made.stats["map"]["new_keyframes"] == made.stats["mapping"]["keyframes"] > 5
    return {"loop": loop, "sweep": sweep, "kidnapped": kidnapped, "map": base / "room.map", "mapping": base / "mapping"}


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def test_a_map_file_holds_what_the_run_made(room):
    with slamkit.Map.open(room["map"]) as m:
        info = m.info()
        assert len(info.sessions) == 1 and info.sessions[0].finished is not None
        stats = json.loads((room["mapping"] / "stats.json").read_text())
        assert info.keyframes == stats["mapping"]["keyframes"]
        assert sum(info.edges.values()) == len(stats["mapping"]["edges"])
        # every tracked frame, at its keyframe's saved pose: the run's own optimized trajectory
        t, T = read_tum(room["mapping"] / "trajectory.txt")
        saved = m.trajectory(info.sessions[0].id)
        assert np.allclose([p.timestamp for p in saved], t)
        assert np.abs(np.array([p.T_world_cam for p in saved]) - T).max() < 1e-5
        kf = next(m.file.keyframes())
        assert kf.depth_raw.dtype == np.uint16 and kf.features is not None and len(kf.features) > 50
        # the depth as the sensor gave it, lossless: the recording's own first depth PNG
        import cv2
        first_depth = sorted((room["loop"] / "depth").iterdir())[0]
        assert np.array_equal(kf.depth_raw, cv2.imread(str(first_depth), cv2.IMREAD_UNCHANGED))


def test_saving_a_map_changes_no_pose(room, tmp_path):
    slamkit.run(room["loop"], output=tmp_path / "plain")
    for name in ("trajectory.txt", "trajectory_odometry.txt"):
        assert (tmp_path / "plain" / name).read_bytes() == (room["mapping"] / name).read_bytes()


def test_a_second_session_from_another_start_is_localized_and_the_file_untouched(room, tmp_path):
    before = _md5(room["map"])
    r = slamkit.run(room["sweep"], output=tmp_path / "loc", map=room["map"], localize=True)
    assert _md5(room["map"]) == before  # byte for byte
    m = r.stats["map"]
    assert m["localized"] == r.frames == 40 and m["not_localized"] == []
    # in the saved map's frame: the map's own alignment to the ground truth applied, not aligned again
    assert r.stats["evaluation"]["ate_in_saved_frame"]["rmse_m"] < 0.01


def test_a_kidnapped_camera_is_found_again_in_the_saved_map(room, tmp_path):
    r = slamkit.run(room["kidnapped"], output=tmp_path / "kid", map=room["map"], localize=True)
    records = r.stats["per_frame"]
    after = [x for x in records if x["index"] > 31]  # the jump is between frames 29 and 30
    assert after and all(x["status"] == "ok" for x in after)
    assert set(r.stats["map"]["not_localized"]) <= {30, 31}  # at most the frames at the jump
    assert any("relocalized_to" in x for x in records if x["index"] in (30, 31))
    assert r.stats["evaluation"]["ate_in_saved_frame"]["rmse_m"] < 0.01


def test_a_second_session_extends_the_map(room, tmp_path):
    path = tmp_path / "room.map"
    shutil.copy(room["map"], path)
    n0 = slamkit.Map.open(path).info().keyframes
    r = slamkit.run(room["sweep"], output=tmp_path / "ext", map=path)
    info = slamkit.Map.open(path).info()
    assert len(info.sessions) == 2 and info.sessions[1].keyframes == r.stats["map"]["new_keyframes"]
    assert info.keyframes == n0 + r.stats["map"]["new_keyframes"]
    assert r.stats["map"]["localized"] == 40
    assert r.stats["evaluation"]["ate_in_saved_frame"]["rmse_m"] < 0.01
    # the new session's keyframes are linked to the old ones
    with slamkit.Map.open(path) as m:
        old = set(range(n0))
        assert any((e.a in old) != (e.b in old) and e.kind != "segment" for e in m.file.edges())


def test_map_commands(room, tmp_path, capsys):
    assert main(["map", "info", str(room["map"])]) == 0
    out = capsys.readouterr().out
    assert f"slamkit map, schema {SCHEMA_VERSION}" in out and "1 session(s)" in out and "kB per keyframe" in out
    assert main(["map", "export", str(room["map"]), "-o", str(tmp_path / "exp")]) == 0
    exp = tmp_path / "exp"
    assert (exp / "map.ply").stat().st_size > 1000 and (exp / "floorplan.pgm").exists()
    t, _ = read_tum(exp / "trajectory_session1.txt")
    assert len(t) == 90
    assert not (exp / "mesh.ply").exists()  # the map was made without a surface stage
    pytest.importorskip("open3d")
    capsys.readouterr()
    assert main(["map", "export", str(room["map"]), "-o", str(tmp_path / "mesh"), "--set", "surface.type=tsdf",
                 "--set", "surface.voxel_m=0.02", "--set", "surface.truncation_m=0.06"]) == 0
    assert "triangles)" in capsys.readouterr().out
    faces = PlyData.read(str(tmp_path / "mesh" / "mesh.ply"))["face"]
    assert len(faces) > 1000


def test_localize_without_a_map_file_is_one_line(tmp_path, capsys, small_tum):
    code = main(["run", str(small_tum), "-o", str(tmp_path / "r"), "-q", "--map", str(tmp_path / "none.map"),
                 "--localize"])
    assert code == 2
    err = capsys.readouterr().err
    assert "none.map: no such map file; --localize needs a saved map" in err and "Traceback" not in err


@pytest.mark.parametrize("damage", ["truncated", "newer", "foreign", "not_sqlite"])
def test_a_damaged_foreign_or_newer_map_is_one_line(room, tmp_path, capsys, damage):
    path = tmp_path / "bad.map"
    shutil.copy(room["map"], path)
    if damage == "truncated":
        with path.open("r+b") as fh:
            fh.truncate(path.stat().st_size // 2)
        expect = "is damaged"
    elif damage == "newer":
        with sqlite3.connect(path) as c:
            c.execute("UPDATE meta SET value = '7' WHERE key = 'schema'")
        expect = "was written by a newer slamkit"
    elif damage == "foreign":
        path.unlink()
        with sqlite3.connect(path) as c:
            c.execute("CREATE TABLE things (x)")
        expect = "is an SQLite database but not a slamkit map"
    else:
        path.write_bytes(b"PLY\n" + os.urandom(2000))
        expect = "is not a slamkit map (not an SQLite database)"
    for argv in (["map", "info", str(path)], ["run", str(room["sweep"]), "-q", "-o", str(tmp_path / "r"), "--map",
                                              str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert expect in err and str(path) in err and "Traceback" not in err
        shutil.rmtree(tmp_path / "r", ignore_errors=True)


@pytest.mark.slow
def test_a_killed_run_leaves_a_map_that_opens(room, tmp_path):
    """SIGKILL while the map is written: the file opens with every keyframe committed before it, and a new session
    can be added to it."""
    path = tmp_path / "killed.map"
    proc = subprocess.Popen([sys.executable, "-m", "slamkit.cli", "run", str(room["loop"]), "-q", "-o",
                             str(tmp_path / "r"), "--map", str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    committed = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if path.exists():
                try:
                    with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.1) as c:
                        committed = c.execute("SELECT COUNT(*) FROM keyframes").fetchone()[0]
                except sqlite3.Error:
                    continue
                if committed >= 3:
                    break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert committed >= 3, "the run did not commit keyframes in time"
    info = slamkit.Map.open(path).info()
    assert info.keyframes >= committed and info.sessions[0].finished is None
    r = slamkit.run(room["sweep"], output=tmp_path / "again", map=path)
    assert r.stats["map"]["saved_keyframes"] == info.keyframes and r.tracked == 40


def test_merging_places_b_in_as_frame(room, tmp_path, capsys):
    b = tmp_path / "b.map"
    r = slamkit.run(room["sweep"], output=tmp_path / "b", map=b)  # a map of its own: its frame is its first camera
    assert r.stats["map"]["saved_keyframes"] == 0
    out = tmp_path / "merged.map"
    assert main(["map", "merge", str(room["map"]), str(b), "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert "verified link(s) between them" in said and "left apart" not in said
    with slamkit.Map.open(out) as m, slamkit.Map.open(room["map"]) as a:
        info = m.info()
        assert len(info.sessions) == 2 and info.keyframes == a.info().keyframes + r.stats["map"]["new_keyframes"]
        assert info.sessions[1].summary["merged_from"] == str(b.resolve())
        # A's keyframes stay where A has them; B's trajectory lands on the ground truth in A's frame
        assert np.abs(np.array([T for _, _, T in m.file.poses()[:a.info().keyframes]])
                      - np.array([T for _, _, T in a.file.poses()])).max() < 1e-3
        T_gt_map = np.array(info.sessions[0].summary["T_gt_map"])
        from slamkit.core.evaluation import ate_in_frame

        traj = m.trajectory(2)
        gt_t, gt_T = read_tum(room["sweep"] / "groundtruth.txt")
        ate = ate_in_frame(np.array([p.timestamp for p in traj]), np.array([p.T_world_cam for p in traj]), gt_t, gt_T,
                           T_gt_map)
        assert ate.n_pairs == 40 and ate.rmse_m < 0.01


def test_maps_that_nothing_links_are_not_merged(room, tmp_path, capsys):
    other = make_tum_folder(tmp_path / "other_room", ["source.seed=7", "source.n_frames=20"])
    b = tmp_path / "other.map"
    slamkit.run(other, output=tmp_path / "o", map=b)
    out = tmp_path / "merged.map"
    assert main(["map", "merge", str(room["map"]), str(b), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"nothing links {b} to {room['map']}" in err and "not merged" in err
    assert not out.exists() and not list(tmp_path.glob(".merged.map*"))


def test_the_live_view_shows_the_saved_map_before_the_first_frame(room, tmp_path):
    from slamkit.view.live import LiveView

    backend = RecordingView()
    view = LiveView(backend)
    try:
        slamkit.Session.open(room["sweep"]).run(tmp_path / "v", observers=[view], map=room["map"], localize=True)
    finally:
        view.close()
    n = slamkit.Map.open(room["map"]).info().keyframes
    first_frame = backend.order.index(("frame", 0))
    drawn = [k for kind, k in backend.order[:first_frame] if kind == "keyframe"]
    assert drawn[:n] == list(range(n)) and all(k >= n for k in drawn[n:])  # then the session's own
