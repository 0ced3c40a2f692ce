#!/usr/bin/env python3
"""End-to-end pipeline benchmark (the same as `slamkit bench`): the default config and every named config
in configs/ on the real TUM excerpts in ../shared/data (when present) and a synthetic recording.

    python benchmarks/pipeline.py                                    # all configs, all recordings
    python benchmarks/pipeline.py --config configs/fast.yaml --recording ../shared/data/tum_fr1_xyz_head150
    python benchmarks/pipeline.py --set registration.type=irls --set registration.type=gicp   # one row each
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from slamkit.bench import bench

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
    rows = bench(args.recording or default_recordings(), variants, echo=lambda s: print(s, flush=True))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
