#!/usr/bin/env python3
"""End-to-end pipeline benchmark: ATE, frames per second, per-stage milliseconds and peak memory.

Each (recording, config) pair runs `slamkit run` in its own process (so peak RSS is that run's alone) and the
table is built from the run's stats.json. By default it runs the default config on the real TUM excerpts
in ../shared/data (when present) and on the built-in sample.

    python benchmarks/pipeline.py                                  # defaults
    python benchmarks/pipeline.py --config configs/thesis.yaml --recording ../shared/data/tum_fr1_xyz_head150
    python benchmarks/pipeline.py --set registration.type=irls --set registration.type=gicp   # one row each
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
STAGES = ("decode", "preprocess", "features", "matching", "estimation", "icp_prepare", "icp", "total")


def default_recordings() -> list[Path]:
    real = sorted(p for p in SHARED.glob("*") if (p / "rgb.txt").exists()) if SHARED.exists() else []
    return [*real, ROOT / "recordings" / "sample_room"]


def run_one(recording: Path, config: str | None, overrides: list[str], out: Path) -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "slamkit.cli", "run", str(recording), "-o", str(out), "-q"]
    if config:
        cmd += ["--config", config]
    for o in overrides:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(err.strip().splitlines()[-1] if err.strip() else f"exit {status}")
    return json.loads((out / "stats.json").read_text()), usage.ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", action="append", type=Path, help="recording(s) (default: shared data + sample)")
    ap.add_argument("--config", action="append", help="pipeline YAML(s); each is a row")
    ap.add_argument("--set", action="append", default=[], help="a variant: one row per --set (KEY=VALUE[,KEY=VALUE])")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args()
    recordings = args.recording or default_recordings()
    variants: list[tuple[str, str | None, list[str]]] = []
    for cfg in args.config or [None]:
        if args.set:
            variants += [(f"{Path(cfg).stem + ' ' if cfg else ''}{s}", cfg, s.split(",")) for s in args.set]
        else:
            variants.append((Path(cfg).stem if cfg else "default", cfg, []))
    rows = []
    header = ["recording", "variant", "frames", "lost", "ATE cm", "fps", *[f"{s} ms" for s in STAGES], "p95 total", "RSS MB"]
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    with tempfile.TemporaryDirectory() as tmp:
        for rec in recordings:
            for i, (label, cfg, overrides) in enumerate(variants):
                out = Path(tmp) / f"{rec.name}-{i}"
                try:
                    stats, rss = run_one(rec, cfg, overrides, out)
                except RuntimeError as exc:
                    print(f"{rec.name} | {label} | failed: {exc}")
                    continue
                ate = (stats.get("evaluation") or {}).get("ate", {}).get("rmse_m")
                sm = stats["stage_ms"]
                row = {
                    "recording": rec.name, "variant": label, "frames": stats["frames"], "lost": stats["lost"],
                    "ate_cm": None if ate is None else round(ate * 100, 2), "fps": stats["fps"],
                    **{f"{s}_ms": round(sm[s]["median"], 1) if s in sm else None for s in STAGES},
                    "total_p95_ms": round(sm["total"]["p95"], 1), "rss_mb": round(rss, 0),
                }
                rows.append(row)
                vals = [row["recording"], label, row["frames"], row["lost"], row["ate_cm"], row["fps"],
                        *[row[f"{s}_ms"] if row[f"{s}_ms"] is not None else "-" for s in STAGES],
                        row["total_p95_ms"], row["rss_mb"]]
                print(" | ".join(str(v) for v in vals), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
