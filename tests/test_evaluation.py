from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slamkit.cli import main
from slamkit.core.errors import DataError
from slamkit.core.evaluation import evaluate
from slamkit.core.geometry import se3
from slamkit.core.types import StampedPose
from slamkit.io.trajectory import read_tum, write_tum


def _trajectories(tmp_path, n=200, noise=0.01, seed=0):
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) / 30.0
    gt = [se3(Rotation.from_rotvec([0, 0.3 * np.sin(0.2 * k), 0.01 * k]).as_matrix(),
              [np.sin(0.05 * k), 0.5 * np.cos(0.03 * k), 0.002 * k]) for k in range(n)]
    offset = se3(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [1.0, 2.0, -0.5])  # unknown world frame
    est = [offset @ T @ se3(Rotation.from_rotvec(rng.normal(0, 0.005, 3)).as_matrix(), rng.normal(0, noise, 3))
           for T in gt]
    write_tum(tmp_path / "gt.txt", [StampedPose(a, b) for a, b in zip(t, gt)])
    write_tum(tmp_path / "est.txt", [StampedPose(a + 0.003, b) for a, b in zip(t, est)])  # 3 ms clock jitter
    return tmp_path / "est.txt", tmp_path / "gt.txt"


def _evo_ape_rmse(gt: Path, est: Path, max_dt: float) -> float:
    exe = Path(sys.executable).parent / "evo_ape"
    out = subprocess.run([str(exe), "tum", str(gt), str(est), "--align", "--t_max_diff", str(max_dt)],
                         capture_output=True, text=True, check=True).stdout
    return float(re.search(r"rmse\s+([0-9.eE+-]+)", out).group(1))


def test_ate_equals_evo_ape_with_alignment(tmp_path):
    est, gt = _trajectories(tmp_path)
    t, T = read_tum(est)
    tg, Tg = read_tum(gt)
    ours = evaluate(t, T, tg, Tg, max_dt=0.02)
    assert ours["ate"]["rmse_m"] == pytest.approx(_evo_ape_rmse(gt, est, 0.02), abs=1e-6)  # evo prints 6 decimals
    assert 0.01 < ours["ate"]["rmse_m"] < 0.03  # the injected 1 cm per axis noise, after removing the offset
    assert ours["ate"]["n_pairs"] == 200
    assert {"per_frame_translation_m", "per_second_rotation_deg"} <= set(ours["rpe"])


def test_eval_cli_json_and_text(tmp_path, capsys):
    est, gt = _trajectories(tmp_path)
    assert main(["eval", str(est), str(gt), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["alignment"] == "se3" and data["max_dt_s"] == 0.02
    assert main(["eval", str(est), str(gt)]) == 0
    assert "ATE (se3 aligned, 200 of 200 poses matched within 0.02 s)" in capsys.readouterr().out


def test_messy_trajectory_files_are_read(tmp_path):
    est, _gt = _trajectories(tmp_path, n=50)
    lines = est.read_text().splitlines()
    body = [ln for ln in lines if not ln.startswith("#")]
    messy = ["# a comment", "", *reversed(body), body[3], "   ", "# end"]  # unsorted, a duplicate, blanks
    est.write_text("\n".join(messy) + "\n")
    t, _T = read_tum(est)
    assert len(t) == 50 and np.all(np.diff(t) > 0)


def test_bad_trajectory_files(tmp_path, capsys):
    _est, gt = _trajectories(tmp_path, n=20)
    bad = tmp_path / "nan.txt"
    bad.write_text("1.0 0 0 nan 0 0 0 1\n")
    with pytest.raises(DataError, match=r"nan.txt:1: NaN"):
        read_tum(bad)
    far = tmp_path / "far.txt"
    write_tum(far, [StampedPose(5000.0 + k, np.eye(4)) for k in range(10)])
    assert main(["eval", str(far), str(gt)]) == 2
    assert "only 0 of 10 estimated poses have a ground-truth pose within 0.02 s" in capsys.readouterr().err


def test_offset_scan_finds_a_camera_clock_lag(tmp_path, capsys):
    """Estimated stamps 30 ms late (driver latency): the scan's minimum is at -30 ms, the score stays at 0."""
    est, gt = _trajectories(tmp_path, noise=0.002)
    t, T = read_tum(est)
    write_tum(tmp_path / "late.txt", [StampedPose(a + 0.027, b) for a, b in zip(t, T)])  # 3 + 27 = 30 ms late
    assert main(["eval", str(tmp_path / "late.txt"), str(gt), "--scan-offset", "0.05", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    scan = {round(s["offset_s"], 3): s["ate_rmse_m"] for s in data["offset_scan"]}
    best = min(scan, key=scan.get)
    assert best == -0.03 and scan[best] < 0.5 * data["ate"]["rmse_m"]
    assert data["offset_s"] == 0.0
    assert main(["eval", str(tmp_path / "late.txt"), str(gt), "--offset", "-0.03", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ate"]["rmse_m"] == pytest.approx(scan[-0.03])


def test_a_pose_that_rounds_to_zero_is_written_the_same_whatever_its_sign():
    from slamkit.io.trajectory import format_tum_line

    T = np.eye(4)
    T[:3, 3] = (-1e-12, 1e-12, -0.25)  # an optimizer's noise around a held keyframe, and a real value
    assert format_tum_line(1.0, T) == "1.000000 0.000000000 0.000000000 -0.250000000 0.000000000 0.000000000 0.000000000 1.000000000"
