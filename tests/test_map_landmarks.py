"""The bundle adjustment's landmarks in the map file: saved with the keyframes, found again by a second session and
adjusted with it, made for a map saved without them, carried by a merge; and a file of schema 1 (before landmarks)
read as it is and migrated when it is written."""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

import slamkit
from slamkit.cli import main
from slamkit.io.mapfile import SCHEMA_VERSION, MapFile

BA = ["bundle_adjustment.type=gtsam"]


@pytest.fixture(scope="module")
def room(tmp_path_factory, room_recordings) -> dict[str, Path]:
    """A loop around the synthetic room mapped with bundle adjustment, one without, and a sweep from elsewhere."""
    base = tmp_path_factory.mktemp("landmarks")
    loop, sweep = room_recordings["loop"], room_recordings["sweep"]
    made = slamkit.run(loop, output=base / "mapped", map=base / "ba.map", overrides=BA)
    slamkit.run(loop, output=base / "plain", map=base / "plain.map")
    return {"loop": loop, "sweep": sweep, "ba": base / "ba.map", "plain": base / "plain.map",
            "stats": made.stats}


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _reprojection(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Every saved observation's pixel and depth error: its landmark, placed by its anchor keyframe's saved pose,
    seen from the observing keyframe's saved pose."""
    with slamkit.Map.open(path) as m:
        rows = m.file.landmarks()
        poses = {k: T for k, _, T in m.file.poses()}
        cam = m.file.sessions()[0].camera
    row = np.searchsorted(rows.ids, rows.o_lm)
    assert np.array_equal(rows.ids[row], rows.o_lm), "an observation of a landmark the file does not have"
    A = np.stack([poses[int(k)] for k in rows.anchor[row]])
    world = np.einsum("nij,nj->ni", A[:, :3, :3], rows.p_anchor[row]) + A[:, :3, 3]
    K = np.stack([poses[int(k)] for k in rows.o_kf])
    p = np.einsum("nji,nj->ni", K[:, :3, :3], world - K[:, :3, 3])
    uv = np.column_stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy])
    return np.linalg.norm(uv - rows.o_uv, axis=1), np.abs(p[:, 2] - rows.o_z)


def test_the_landmarks_are_saved_and_agree_with_the_saved_poses(room):
    ba = room["stats"]["mapping"]["bundle_adjustment"]
    with slamkit.Map.open(room["ba"]) as m:
        info = m.info()
        assert info.schema == SCHEMA_VERSION
        assert (info.landmarks, info.observations) == (ba["landmarks"], ba["observations"]) and info.landmarks > 500
        assert f"{info.landmarks} landmarks" in "\n".join(info.lines())
    pixel, depth = _reprojection(room["ba"])
    assert np.median(pixel) < 0.5 and np.percentile(pixel, 90) < 1.5
    assert np.median(depth) < 0.01
    with slamkit.Map.open(room["plain"]) as m:
        assert m.info().landmarks == 0 and "mapped without bundle adjustment" in "\n".join(m.info().lines())


def test_a_second_session_finds_the_saved_landmarks_and_is_adjusted_with_them(room, tmp_path):
    path = tmp_path / "ext.map"
    shutil.copy(room["ba"], path)
    n0 = slamkit.Map.open(path).info().keyframes
    r = slamkit.run(room["sweep"], output=tmp_path / "ext", map=path, overrides=BA)
    ba = r.stats["mapping"]["bundle_adjustment"]
    assert r.stats["map"]["localized"] == 30 and r.stats["evaluation"]["ate_in_saved_frame"]["rmse_m"] < 0.01
    assert ba["saved_keyframes"] == n0 and ba["saved_landmarks_found"] > 50
    assert ba["global"]["keyframes"] == n0 + r.stats["map"]["new_keyframes"]  # one adjustment over both sessions
    with slamkit.Map.open(path) as m:
        assert (m.info().landmarks, m.info().observations) == (ba["landmarks"], ba["observations"])
        rows = m.file.landmarks()
    anchor = dict(zip(rows.ids.tolist(), rows.anchor.tolist()))
    across = sum(kf >= n0 and anchor[lm] < n0 for lm, kf in zip(rows.o_lm.tolist(), rows.o_kf.tolist()))
    assert across == ba["observations_of_saved_landmarks"] > 50
    pixel, _ = _reprojection(path)
    assert np.median(pixel) < 0.5


def test_localizing_with_bundle_adjustment_leaves_the_map_as_it_was(room, tmp_path):
    before = _md5(room["ba"])
    saved = {k: T for k, _, T in slamkit.Map.open(room["ba"]).file.poses()}
    r = slamkit.run(room["sweep"], output=tmp_path / "loc", map=room["ba"], localize=True, overrides=BA)
    assert _md5(room["ba"]) == before
    ba = r.stats["mapping"]["bundle_adjustment"]
    assert ba["saved_landmarks_found"] > 50 and r.stats["map"]["localized"] == 30
    assert r.stats["evaluation"]["ate_in_saved_frame"]["rmse_m"] < 0.01
    # the saved keyframes were held by every adjustment: their final poses are the saved ones
    final = r.stats["mapping"]["bundle_adjustment"]["global"]
    assert final is not None and final["keyframes"] < len(saved) + r.stats["map"]["new_keyframes"] + 1
    graph = (tmp_path / "loc" / "keyframes.g2o").read_text().splitlines()
    vertices = {int(x.split()[1]): np.array(x.split()[2:5], float) for x in graph if x.startswith("VERTEX_SE3")}
    # (held by priors of 1e-6 sigma, not by constants: a few micrometres)
    assert max(np.abs(vertices[k] - T[:3, 3]).max() for k, T in saved.items()) < 1e-4


def test_a_map_saved_without_landmarks_gets_them_from_its_keyframes(room, tmp_path):
    path = tmp_path / "plain.map"
    shutil.copy(room["plain"], path)
    n0 = slamkit.Map.open(path).info().keyframes
    r = slamkit.run(room["sweep"], output=tmp_path / "ext", map=path, overrides=BA)
    assert r.stats["mapping"]["bundle_adjustment"]["saved_landmarks_found"] > 50
    with slamkit.Map.open(path) as m:
        rows = m.file.landmarks()
    assert set(range(n0)) <= set(rows.o_kf.tolist())  # the first session's keyframes observe landmarks now
    pixel, _ = _reprojection(path)
    assert np.median(pixel) < 0.5


def test_a_merge_carries_both_maps_landmarks(room, tmp_path, capsys):
    b = tmp_path / "b.map"
    slamkit.run(room["sweep"], output=tmp_path / "b", map=b, overrides=BA)
    out = tmp_path / "merged.map"
    assert main(["map", "merge", str(room["ba"]), str(b), "-o", str(out)]) == 0
    with slamkit.Map.open(room["ba"]) as fa, slamkit.Map.open(b) as fb, slamkit.Map.open(out) as fc:
        a_info, b_info, c_info = fa.info(), fb.info(), fc.info()
        rows = fc.file.landmarks()
    assert c_info.landmarks == a_info.landmarks + b_info.landmarks
    assert c_info.observations == a_info.observations + b_info.observations
    assert set(rows.anchor.tolist()) | set(rows.o_kf.tolist()) <= set(range(c_info.keyframes))
    assert rows.o_kf.max() >= a_info.keyframes  # B's observations moved past A's keyframes
    pixel, _ = _reprojection(out)
    assert np.median(pixel) < 1.0


def _as_schema_1(src: Path, path: Path) -> None:
    shutil.copy(src, path)
    with sqlite3.connect(path) as c:
        c.execute("DROP TABLE observations")
        c.execute("DROP TABLE landmarks")
        c.execute("UPDATE meta SET value = '1' WHERE key = 'schema'")


def test_a_schema_1_map_is_read_as_it_is_and_migrated_when_written(room, tmp_path):
    path = tmp_path / "old.map"
    _as_schema_1(room["plain"], path)
    before = _md5(path)
    r = slamkit.run(room["sweep"], output=tmp_path / "loc", map=path, localize=True, overrides=BA)
    assert _md5(path) == before and r.stats["map"]["localized"] == 30  # read only: nothing migrated
    with slamkit.Map.open(path) as m:
        assert m.info().schema == 1 and len(m.file.landmarks()) == 0
    with MapFile.open(path) as f:  # opened for writing (as a session that extends it): migrated in place
        assert f.schema == SCHEMA_VERSION and len(f.landmarks()) == 0
    with sqlite3.connect(path) as c:
        assert c.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone() == (str(SCHEMA_VERSION),)
        assert {"landmarks", "observations"} <= {r[0] for r in c.execute("SELECT name FROM sqlite_master")}


def test_damaged_landmarks_are_one_line(room, tmp_path, capsys):
    path = tmp_path / "bad.map"
    shutil.copy(room["ba"], path)
    with sqlite3.connect(path) as c:
        c.execute("UPDATE landmarks SET descriptor_feature = 1000000 WHERE id = (SELECT MIN(id) FROM landmarks)")
    code = main(["run", str(room["sweep"]), "-q", "-o", str(tmp_path / "r"), "--map", str(path), "--set", BA[0]])
    err = capsys.readouterr().err
    assert code == 2 and "its landmarks are damaged" in err and str(path) in err and "Traceback" not in err
