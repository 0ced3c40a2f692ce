"""``slamkit compare``: variants side by side on recordings and start frames; statistics, tables, plots, a report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..session.recording import sample_recording
from ..tools.compare import Plan, Study, Variant, base_config_file, compare, load_study, make_executor, parse_vary
from ..tools.report import summary_lines
from ._common import EXIT_FAILED, EXIT_OK, say


def register(sub: Any) -> None:
    co = sub.add_parser("compare", help="run variants side by side on recordings; statistics, tables, plots, a report")
    co.add_argument("recordings", nargs="*", help="recordings (default: the built-in sample)")
    co.add_argument("--config", "-c", help="base pipeline YAML (instead of the study's)")
    co.add_argument("--vary", action="append", metavar="KEY=V1,V2", help="one axis of variants (product of all)")
    co.add_argument("--study", help="YAML file of named variants, their base pipeline and a reference (configs/studies/)")
    co.add_argument("--starts", type=int, nargs="+", default=[0], metavar="FRAME",
                    help="run each recording from these first frames (each one a paired sample)")
    co.add_argument("--repeat", type=int, default=1, help="runs per sample and variant (the timings' spread)")
    co.add_argument("--jobs", "-j", type=int, default=1, help="runs at a time (local processes, or a local Ray's CPUs)")
    co.add_argument("--executor", choices=["local", "ray"], default="local", help="where the runs execute")
    co.add_argument("--address", help="Ray: the cluster to join (ray://HOST:10001, or auto); default: a Ray started here")
    co.add_argument("--cpus-per-task", type=float, default=1.0, help="Ray: CPUs each run reserves")
    co.add_argument("--ship", action="store_true",
                    help="Ray: send the recordings to the workers through the object store (no shared file system)")
    co.add_argument("--alpha", type=float, default=0.05, help="significance level of the paired tests")
    co.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    co.add_argument("--output", "-o", required=True, help="output folder (rerun with the same one to resume)")
    co.set_defaults(func=main)


def _variants(args: argparse.Namespace, study: Study | None) -> list[Variant]:
    variants = parse_vary(args.vary or [])
    if study is None:
        return variants
    if not args.vary:
        return study.variants
    return [Variant(f"{s.name} {v.name}", s.overrides + v.overrides) for s in study.variants for v in variants]


#: what a Ray started here exposes (measured with Ray 2.61, whose ray.init has no setting that keeps them on loopback)
RAY_PORTS = ("the Ray started for this comparison listens on every network interface while it runs (its GCS and "
             "raylet ports; Ray offers no loopback-only setting): on a network you do not trust, use --executor "
             "local, or a firewall")


def main(args: argparse.Namespace) -> int:
    study = load_study(Path(args.study)) if args.study else None
    output = Path(args.output)
    config = args.config or (base_config_file(study, output) if study else None)
    plan = Plan(tuple(args.recordings) or (str(sample_recording()),), tuple(_variants(args, study)), output, config,
                tuple(args.starts), args.repeat, study.reference if study else None, args.alpha)
    executor = make_executor(args.executor, args.jobs, args.address, args.cpus_per_task, args.ship)
    if args.executor == "ray" and not args.address:
        say(f"warning: {RAY_PORTS}")
    rows = compare(plan, executor, progress=not args.quiet)
    failed = sum(1 for r in rows if r["status"] != "ok")
    for line in summary_lines(rows, plan):
        print(line)
    print(f"{len(rows)} runs ({failed} failed): {output}/report.html, results.csv, results.json")
    return EXIT_FAILED if failed == len(rows) else EXIT_OK
