"""Maps that last: a map made from one recording, then a second recording of the same place localized in it
(``--map FILE --localize``) and, separately, added to it as a second session (``--map FILE``).

Per pair: the share of the second recording's frames localized in the saved map, its ATE in the saved map's frame
(the first session's alignment to the ground truth applied, the second session not aligned again) beside its ATE
tracked on its own (aligned on its own), the map file's size per keyframe, the time to open and load the map, the
time the first frame took to be placed in it (relocalization, where it was relocalized at once), and the
processing milliseconds per frame (after decoding, median) localized against tracked alone. With bundle adjustment
(``bundle_adjustment.type=gtsam`` in every run of the row) the map file holds the landmarks, and the second session
finds the saved ones again (``saved landmarks found``) and is adjusted with them.

Then the two recordings streamed at once by two robots (``slamkit stream --reliable --rate 0``) to one server
with one map (``slamkit serve --map FILE``), on loopback: per robot, its frames localized in the map (joined to the
map's first keyframe), its ATE in the map's frame (the first robot's alignment to its ground truth applied to both,
from the trajectories at the final poses), its processing ms per frame (median, the wait for the other robot's turn
excluded) and its pose latency (robot send to pose back: in an upload as fast as the server takes it, mostly the
frames of the robot's window waiting, not a live stream's latency). Which robot's keyframes come first, and so
the map, depends on the order the frames arrive in.

    python benchmarks/map_sessions.py --write docs/benchmarks/maps.md
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from _tables import Tables

import slamkit
from slamkit.core.evaluation import ate_in_frame, evaluate
from slamkit.io.trajectory import read_tum
from slamkit.testing import make_tum_folder

ROOT = Path(__file__).resolve().parents[1]


def _cm(ev: dict[str, Any] | None, key: str) -> str:
    v = (ev or {}).get(key) or {}
    return f"{v['rmse_m'] * 100:.2f}" if "rmse_m" in v else "-"


def _first_frame(stats: dict[str, Any]) -> str:
    r = stats["per_frame"][0]
    how = "relocalized" if "relocalized_to" in r else "own segment, joined later" if stats["map"]["localized"] else "own segment"
    return f"{how}, {r['timings_ms'].get('relocalization', 0.0):.0f} ms"


BA = ["bundle_adjustment.type=gtsam"]


def pair(echo: Tables, name: str, first: Path, second: Path, tmp: Path, overrides: Sequence[str] = ()) -> None:
    tag = f"{name}{'-ba' if overrides else ''}"
    map_path = tmp / f"{tag}.map"
    made = slamkit.run(first, output=tmp / f"{tag}-map", map=map_path, overrides=overrides)
    alone = slamkit.run(second, output=tmp / f"{tag}-alone", overrides=overrides)
    size_kb = map_path.stat().st_size / made.stats["map"]["new_keyframes"] / 1024
    for mode in ("localize", "extend"):
        path = map_path if mode == "localize" else shutil.copy(map_path, tmp / f"{tag}-extend.map")
        r = slamkit.run(second, output=tmp / f"{tag}-{mode}", map=path, localize=mode == "localize", overrides=overrides)
        m, ev = r.stats["map"], r.stats.get("evaluation")
        ms = r.stats["stage_ms"]["total"]["median"]
        found = (r.stats["mapping"]["bundle_adjustment"] or {}).get("saved_landmarks_found", "-")
        echo(f"| {name} | {'BA' if overrides else '-'} | {mode} | {m['localized']} / {r.frames} "
             f"({m['localized'] / r.frames:.1%}) | {found} | "
             f"{_cm(ev, 'ate_in_saved_frame')} | {_cm(ev, 'ate')} | {_cm(alone.stats.get('evaluation'), 'ate')} | "
             f"{size_kb:.0f} | {m['open_s'] + m['load_s']:.2f} | {_first_frame(r.stats)} | {ms:.1f} | "
             f"{alone.stats['stage_ms']['total']['median']:.1f} |")


def _ground_truth(folder: Path) -> tuple[Any, Any]:
    gt = slamkit.Session.open(folder).source().ground_truth() or []
    return np.array([p.timestamp for p in gt]), np.array([p.T_world_cam for p in gt])


def served(echo: Tables, name: str, first: Path, second: Path, tmp: Path) -> None:
    """Two robots streaming ``first`` and ``second`` at once into one served map."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cli = [sys.executable, "-m", "slamkit.cli"]
    out = tmp / f"{name}-served"
    server = subprocess.Popen([*cli, "serve", "--listen", f"tcp/127.0.0.1:{port}", "-o", str(out), "--map",
                               str(tmp / f"{name}-served.map")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    assert server.stdout is not None
    while "listening" not in (line := server.stdout.readline()):
        assert line, "the server did not start"
    robots = [subprocess.Popen([*cli, "stream", str(rec), "--to", f"tcp/127.0.0.1:{port}", "--robot", robot,
                                "--reliable", "--rate", "0", "-q", "--report", str(tmp / f"{robot}.json")])
              for robot, rec in (("r1", first), ("r2", second))]
    for p in robots:
        p.wait(timeout=900)
    server.send_signal(signal.SIGINT)
    server.communicate(timeout=300)
    T_gt_map = None
    for robot, rec in (("r1", first), ("r2", second)):
        t, T = read_tum(out / "map" / f"trajectory_{robot}.txt")
        t_gt, T_gt = _ground_truth(rec)
        if T_gt_map is None:  # the map's frame is the first robot's: its alignment places both
            T_gt_map = np.array(evaluate(t, T, t_gt, T_gt)["T_gt_est"])
        ate = ate_in_frame(t, T, t_gt, T_gt, T_gt_map)
        stats = json.loads((out / robot / "stats.json").read_text())
        report = json.loads((tmp / f"{robot}.json").read_text())
        m = stats["map"]
        echo(f"| {name} | {robot}: {rec.name} | {m['localized']} / {stats['frames']} "
             f"({m['localized'] / stats['frames']:.1%}) | {ate.rmse_m * 100:.2f} | "
             f"{stats['stage_ms']['total']['median']:.1f} | {report['latency_p50_ms']:.0f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    echo = Tables("Maps across sessions", __doc__.split("\n\n")[1].replace("\n", " "), args.write)
    echo("| map, then | adjustment | second session | frames localized | saved landmarks found | ATE in the saved "
         "frame cm | ATE, own alignment cm | tracked alone cm | map kB per keyframe | open s | first frame | ms/frame "
         "| ms/frame alone |")
    echo("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    data = ROOT.parent / "shared" / "data"
    xyz, rpy = data / "tum_fr1_xyz_head150", data / "tum_fr1_rpy_head150"
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        if xyz.exists() and rpy.exists():
            for overrides in ((), BA):
                pair(echo, "fr1_xyz, then fr1_rpy", xyz, rpy, tmp, overrides)
                pair(echo, "fr1_rpy, then fr1_xyz", rpy, xyz, tmp, overrides)
        loop = make_tum_folder(tmp / "loop", ["source.path=loop", "source.n_frames=90"])
        sweep = make_tum_folder(tmp / "sweep", ["source.path=sweep", "source.n_frames=40"])
        for overrides in ((), BA):
            pair(echo, "synthetic loop, then a sweep", loop, sweep, tmp, overrides)
        for line in ("", "## Two robots, one served map", "", __doc__.split("\n\n")[2].replace("\n", " "), "",
                     "| recordings | robot | frames localized | ATE in the map's frame cm | ms/frame | "
                     "pose latency p50 ms |", "|---|---|---|---|---|---|"):
            echo(line)
        if xyz.exists() and rpy.exists():
            served(echo, "fr1_xyz and fr1_rpy at once", xyz, rpy, tmp)
        served(echo, "synthetic loop and a sweep at once", loop, sweep, tmp)
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
