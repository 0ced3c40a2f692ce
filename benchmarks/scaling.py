#!/usr/bin/env python3
"""Scaling: time per frame and memory over long synthetic runs (the camera circles the room again and again).

For each length it prints frames, keyframes, median ms per frame over the first and the last 10% of frames,
peak RSS, and the fused map's size; flat map bytes with growing frame counts show memory bounded by the
scene, and the keyframe count shows what still grows.

    python benchmarks/scaling.py --frames 300 1000 5000 [--config configs/fast.yaml]   # default pipeline if none
    python benchmarks/scaling.py --frames 150 450 --set keyframes.type=every_frame \
        --vary mapping.hot_keyframes=10,null                                           # keyframe memory growth
    python benchmarks/scaling.py ... --write docs/benchmarks/scaling.md                 # a dated page
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from _tables import Tables

ROOT = Path(__file__).resolve().parents[1]

ABOUT = """The synthetic 320x240 room, the camera circling it (one turn every `--frames-per-turn` frames), rendered in
the reader thread beside the processing: the milliseconds include that contention. Per run: keyframes, median
processing milliseconds per frame over the first and the last 10 % of frames, peak memory (RSS), the fused map's
points and bytes, ATE. Flat map bytes and time per frame with growing frame counts show memory and time bounded by
the scene; the keyframe count shows what still grows."""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[300, 1000])
    ap.add_argument("--config", help="pipeline YAML (default: the default pipeline)")
    ap.add_argument("--frames-per-turn", type=int, default=150)
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE override for every run")
    ap.add_argument("--vary", help="KEY=V1,V2: a row per value and length")
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    ap.add_argument("--title", default="Scaling over long runs", help="the page's title (with --write)")
    args = ap.parse_args()
    key, _, values = (args.vary or "").partition("=")
    variants = [[f"{key}={v}"] for v in values.split(",")] if args.vary else [[]]
    echo = Tables(args.title, ABOUT, args.write)
    echo("| variant | frames | keyframes | ms/frame first 10% | ms/frame last 10% | peak RSS MB | map points | map MB | ATE cm |")
    echo("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for variant in variants:
            for n in args.frames:
                out = Path(tmp) / f"run{n}-{len(variant)}"
                overrides = ["source.type=synthetic", "source.path=loop", f"source.n_frames={n}",
                             f"source.turns={n / args.frames_per_turn}", "source.width=320", "source.height=240",
                             *args.set, *variant]
                stats, rss = _run(out, args.config, overrides)  # the synthetic source renders on the fly
                totals = np.array([r["timings_ms"]["total"] for r in stats["per_frame"]])
                k = max(1, n // 10)
                m = stats.get("mapping") or {}
                ate = (stats.get("evaluation") or {}).get("ate", {}).get("rmse_m")
                echo(f"| {' '.join([*args.set, *variant]) or 'default'} | {n} | {m.get('keyframes')} | "
                     f"{np.median(totals[:k]):.1f} | {np.median(totals[-k:]):.1f} | {rss:.0f} | {m.get('map_points')} | "
                     f"{m.get('map_bytes', 0) / 1e6:.1f} | {ate * 100 if ate else float('nan'):.2f} |")
    echo.close()
    return 0


def _run(out: Path, config: str | None, overrides: list[str]) -> tuple[dict, float]:
    import os
    import subprocess

    cmd = [sys.executable, "-m", "slamkit.cli", "run", "-o", str(out), "-q", *(["--config", config] if config else [])]
    for o in overrides:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"run failed: {proc.stderr.read() if proc.stderr else status}")
    return json.loads((out / "stats.json").read_text()), usage.ru_maxrss / 1024.0


if __name__ == "__main__":
    sys.exit(main())
