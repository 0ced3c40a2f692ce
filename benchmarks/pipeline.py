#!/usr/bin/env python3
"""End-to-end pipeline benchmark (the same as `slamkit bench`): the default config and every named config
in configs/ on the real TUM excerpts in ../shared/data (when present) and the built-in sample.

    python benchmarks/pipeline.py                                    # all configs, all recordings
    python benchmarks/pipeline.py --config configs/fast.yaml --recording ../shared/data/tum_fr1_xyz_head150
    python benchmarks/pipeline.py --set registration.type=irls --set registration.type=gicp   # one row each
    python benchmarks/pipeline.py --starts 0 20 40 60     # each run from four start frames, plus mean ATE
    python benchmarks/pipeline.py --write docs/benchmarks/pipeline.md                         # a dated page

``--config default`` names the default pipeline; ``--set ""`` is a variant without overrides.
ATE on one short excerpt swings by tens of percent with small changes; ``--starts`` runs every (recording,
variant) from several first frames (``source.start``, TUM folders) and adds a table of the ATE per start and its
mean, a steadier basis for comparing settings than one run.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _tables import Tables

from slamkit.tools.bench import bench

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"

ABOUT = """One row per recording and variant, each run in its own process (`slamkit bench`): ATE RMSE in cm after the
pose graph and of the raw odometry, frames per second over the whole run, processing frames per second (1000 /
median ms), median milliseconds per stage, p95 of the total, the mapper's median milliseconds per keyframe (in its
worker thread), the depth latency a run measured before it started and the seconds that took (`-`: it was given;
not in the frames per second), and peak memory. Decoding runs in a reader thread beside the processing: `decode` is
its time, `decode_wait` the time the pipeline waited for it; `total` is the processing of a frame, decoding
excluded."""


def default_recordings() -> list[Path]:
    real = sorted(p for p in SHARED.glob("*") if (p / "rgb.txt").exists()) if SHARED.exists() else []
    return [*real, ROOT / "recordings" / "sample_room"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", action="append", type=Path, help="recording(s) (default: shared data + sample)")
    ap.add_argument("--config", action="append", help="pipeline YAML(s) or 'default'; default: defaults + configs/*.yaml")
    ap.add_argument("--set", action="append", default=[], help="a variant: one row per --set (KEY=VALUE[,KEY=VALUE])")
    ap.add_argument("--starts", type=int, nargs="+", help="run each from these first frames (source.start)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    ap.add_argument("--write", type=Path, help="also write the tables as a dated Markdown page")
    ap.add_argument("--title", default="Pipeline benchmark", help="the page's title (with --write)")
    args = ap.parse_args()
    configs = [None if c == "default" else c for c in args.config] if args.config else \
        [None, *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "configs").glob("*.yaml"))]
    variants: list[tuple[str, str | None, list[str]]] = []
    for cfg in configs:
        name = Path(cfg).stem if cfg else "default"
        if args.set:
            variants += [(f"{name} {s}".strip(), cfg, [o for o in s.split(",") if o]) for s in args.set]
        else:
            variants.append((name, cfg, []))
    if args.starts:
        variants = [(f"{name} start={st}", cfg, [*sets, f"source.start={st}"])
                    for name, cfg, sets in variants for st in args.starts]
    echo = Tables(args.title, ABOUT, args.write)
    rows = bench(args.recording or default_recordings(), variants, echo=echo)
    if args.starts:
        start_means(rows, args.starts, echo)
    echo.close()
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def start_means(rows: list[dict[str, Any]], starts: list[int], echo: Callable[[str], None]) -> None:
    """ATE (cm, optimized) per start frame and its mean, one row per recording and variant."""
    table: dict[tuple[str, str], dict[int, float | None]] = {}
    for r in rows:
        name, _, st = r["variant"].rpartition(" start=")
        table.setdefault((r["recording"], name), {})[int(st)] = r.get("ate_cm")
    echo("")
    echo("| recording | variant | " + " | ".join(f"ATE cm start {s}" for s in starts) + " | mean |")
    echo("|" + " --- |" * (len(starts) + 3))
    for (rec, name), by_start in table.items():
        vals = [by_start.get(s) for s in starts]
        known = [v for v in vals if v is not None]
        mean = f"{sum(known) / len(known):.2f}" if known else "-"
        echo(f"| {rec} | {name} | " + " | ".join("-" if v is None else f"{v:.2f}" for v in vals) + f" | {mean} |")


if __name__ == "__main__":
    sys.exit(main())
