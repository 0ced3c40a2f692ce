#!/usr/bin/env python3
"""End-to-end pipeline benchmark (the same as `slamkit bench`): the default config and every named config
in configs/ on the real TUM excerpts in ../shared/data (when present) and a synthetic recording.

    python benchmarks/pipeline.py                                    # all configs, all recordings
    python benchmarks/pipeline.py --config configs/fast.yaml --recording ../shared/data/tum_fr1_xyz_head150
    python benchmarks/pipeline.py --set registration.type=irls --set registration.type=gicp   # one row each
    python benchmarks/pipeline.py --starts 0 20 40 60     # each run from four start frames, plus mean ATE

ATE on one short excerpt swings by tens of percent with small changes (fr1_rpy above all); ``--starts`` runs
every (recording, variant) from several first frames (``source.start``, TUM folders) and adds a table of the
ATE per start and its mean, a steadier basis for comparing settings than one run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from slamkit.tools.bench import bench

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


def default_recordings() -> list[Path]:
    real = sorted(p for p in SHARED.glob("*") if (p / "rgb.txt").exists()) if SHARED.exists() else []
    return [*real, ROOT / "recordings" / "sample_room"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", action="append", type=Path, help="recording(s) (default: shared data + sample)")
    ap.add_argument("--config", action="append", help="pipeline YAML(s); default: defaults + configs/*.yaml")
    ap.add_argument("--set", action="append", default=[], help="a variant: one row per --set (KEY=VALUE[,KEY=VALUE])")
    ap.add_argument("--starts", type=int, nargs="+", help="run each from these first frames (source.start)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args()
    configs = args.config or [None, *sorted(str(p) for p in (ROOT / "configs").glob("*.yaml"))]
    variants: list[tuple[str, str | None, list[str]]] = []
    for cfg in configs:
        name = Path(cfg).stem if cfg else "default"
        if args.set:
            variants += [(f"{name} {s}", cfg, s.split(",")) for s in args.set]
        else:
            variants.append((name, cfg, []))
    if args.starts:
        variants = [(f"{name} start={st}", cfg, [*sets, f"source.start={st}"])
                    for name, cfg, sets in variants for st in args.starts]
    rows = bench(args.recording or default_recordings(), variants, echo=lambda s: print(s, flush=True))
    if args.starts:
        print_start_means(rows, args.starts)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def print_start_means(rows: list[dict], starts: list[int]) -> None:
    """ATE (cm, optimized) per start frame and its mean, one row per recording and variant."""
    table: dict[tuple[str, str], dict[int, float | None]] = {}
    for r in rows:
        name, _, st = r["variant"].rpartition(" start=")
        table.setdefault((r["recording"], name), {})[int(st)] = r["ate_cm"]
    print("\n| recording | variant | " + " | ".join(f"ATE cm start {s}" for s in starts) + " | mean |")
    print("|" + " --- |" * (len(starts) + 3))
    for (rec, name), by_start in table.items():
        vals = [by_start.get(s) for s in starts]
        known = [v for v in vals if v is not None]
        mean = f"{sum(known) / len(known):.2f}" if known else "-"
        print(f"| {rec} | {name} | " + " | ".join("-" if v is None else str(v) for v in vals) + f" | {mean} |")


if __name__ == "__main__":
    sys.exit(main())
