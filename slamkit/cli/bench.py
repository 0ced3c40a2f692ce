"""``slamkit bench``: frames per second, ms per stage, ATE and peak memory of configs on recordings."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..core.errors import SourceError
from ..session.recording import sample_recording
from ..tools.bench import bench
from ._common import EXIT_USER


def register(sub: Any) -> None:
    be = sub.add_parser("bench", help="frames per second, ms per stage, ATE and memory of configs on recordings")
    be.add_argument("recordings", nargs="*", help="recordings (default: the built-in sample)")
    be.add_argument("--config", "-c", action="append", help="pipeline YAML (repeat for several rows)")
    be.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", help="override for every row")
    be.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    recordings = [Path(r) for r in args.recordings] or [sample_recording()]
    for r in recordings:
        if not r.exists():
            raise SourceError(f"recording {r} does not exist")
    configs = list(args.config or []) or [None]
    variants = [(Path(c).stem if c else "default", c, list(args.set or [])) for c in configs]
    rows = bench(recordings, variants, echo=lambda s: print(s, flush=True))
    return 0 if rows else EXIT_USER
