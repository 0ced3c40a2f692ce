"""``slamkit view RUN``: browse a finished run in Foxglove or Rerun."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..view.browse import browse
from ._common import EXIT_OK, say
from ._view import add_view_options, linger, open_backend_of


def register(sub: Any) -> None:
    v = sub.add_parser("view", help="browse a finished run (trajectory, ground truth, graph, map, stats over time)")
    v.add_argument("run", help="a run folder (what slamkit run wrote)")
    add_view_options(v, default="foxglove")
    v.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    backend = open_backend_of(args)
    try:
        browse(Path(args.run), backend, say)
        linger(backend, args.linger)
    finally:
        backend.close()
    return EXIT_OK
