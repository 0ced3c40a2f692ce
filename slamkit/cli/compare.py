"""``slamkit compare``: variants side by side on recordings; tables, plots and a report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..session.recording import sample_recording
from ..tools.compare import Variant, compare, load_study, parse_vary


def register(sub: Any) -> None:
    co = sub.add_parser("compare", help="run variants side by side on recordings; tables, plots and a report")
    co.add_argument("recordings", nargs="*", help="recordings (default: the built-in sample)")
    co.add_argument("--config", "-c", help="base pipeline YAML")
    co.add_argument("--vary", action="append", metavar="KEY=V1,V2", help="one axis of variants (product of all)")
    co.add_argument("--study", help="YAML file of named variants (see configs/studies/)")
    co.add_argument("--repeat", type=int, default=1, help="runs per variant and recording")
    co.add_argument("--jobs", "-j", type=int, default=1, help="parallel processes")
    co.add_argument("--output", "-o", required=True, help="output folder (rerun with the same one to resume)")
    co.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    variants = parse_vary(args.vary or [])
    if args.study:
        study = load_study(Path(args.study))
        variants = study if not args.vary else [
            Variant(f"{s.name} {v.name}", s.overrides + v.overrides) for s in study for v in variants]
    recordings = list(args.recordings) or [str(sample_recording())]
    rows = compare(recordings, variants, Path(args.output), args.config, args.repeat, args.jobs)
    failed = sum(1 for r in rows if r["status"] != "ok")
    print(f"{len(rows)} rows ({failed} failed): {args.output}/results.csv, results.json, report.html")
    return 0
