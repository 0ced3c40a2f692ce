#!/usr/bin/env python3
"""A recording played as a live sensor (`pipeline.playback_rate`): the excerpt recorded as an MCAP, replayed at
its own rate with and without a live view and the surface; the frames the pipeline kept and dropped, the ATE and
the milliseconds per frame. What a live Kinect with the same pipeline would lose on this machine.

    python benchmarks/playback.py --write docs/benchmarks/playback.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _tables import Tables

ROOT = Path(__file__).resolve().parents[1]
SLAMKIT = [sys.executable, "-m", "slamkit.cli"]
VARIANTS = [
    ("the default", []),
    ("--view foxglove", ["--view", "foxglove", "--linger", "0"]),
    ("surface on", ["--set", "surface.type=tsdf"]),
    ("--view foxglove, surface on", ["--view", "foxglove", "--linger", "0", "--set", "surface.type=tsdf"]),
]
ABOUT = """`slamkit record EXCERPT` (MCAP: JPEG colour, raw depth), then `slamkit run REC.mcap --set
pipeline.playback_rate=R`, each variant REPEATS times, interleaved: each frame is handed over at its time and one the
run has not taken when the next is due is dropped, as a live sensor's driver drops it. kept / dropped: frames of the
recording; ATE over the kept frames after the pose graph; ms per frame: the processing of a kept frame (median, p95);
the view publishes with no client connected."""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", type=Path, default=ROOT.parent / "shared" / "data" / "tum_fr1_xyz_head150")
    ap.add_argument("--rate", type=float, default=1.0, help="the playback rate (1: the recording's own, 30 frames/s)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    echo = Tables("A recording played as a live sensor", ABOUT.replace("REPEATS", str(args.repeats)).replace(
        "EXCERPT", args.recording.name).replace("=R", f"={args.rate:g}"), args.write)
    echo("| variant | run | kept | dropped | ATE cm | ms per frame p50 | p95 |")
    echo("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        mcap = Path(tmp) / "rec.mcap"
        subprocess.run([*SLAMKIT, "record", str(args.recording), "--out", str(mcap), "-q"], check=True)
        rows: dict[str, list[str]] = {name: [] for name, _ in VARIANTS}
        for k in range(args.repeats):
            for name, extra in VARIANTS:
                out = Path(tmp) / f"run{k}_{len(rows[name])}_{VARIANTS.index((name, extra))}"
                subprocess.run([*SLAMKIT, "run", str(mcap), "-o", str(out), "-q", "--set",
                                f"pipeline.playback_rate={args.rate:g}", *extra], check=True, capture_output=True,
                               timeout=600)
                s = json.loads((out / "stats.json").read_text())
                ate = s["evaluation"]["ate"]["rmse_m"] * 100 if s.get("evaluation") else float("nan")
                total = s["stage_ms"]["total"]
                rows[name].append(f"| {name} | {k + 1} | {s['frames']} | {s['dropped_frames']} | {ate:.2f} | "
                                  f"{total['median']:.1f} | {total['p95']:.1f} |")
        for name, _ in VARIANTS:
            for row in rows[name]:
                echo(row)
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
