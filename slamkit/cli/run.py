"""``slamkit run``: the pipeline on a recording, outputs in a run folder."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .._version import __version__
from ..session.session import default_output_dir
from ._common import EXIT_FAILED, EXIT_INTERRUPT, EXIT_OK, add_config_options, open_session
from ._view import add_view_options, close_view, open_view


def register(sub: Any) -> None:
    r = sub.add_parser("run", help="run the pipeline on a recording (default: the built-in sample)")
    r.add_argument("recording", nargs="?", help="TUM-layout folder (or another recording a source accepts)")
    add_config_options(r)
    r.add_argument("--output", "-o", help="output folder (default: runs/<timestamp>)")
    r.add_argument("--overwrite", action="store_true", help="replace a run already in the output folder (its files first)")
    r.add_argument("--map", metavar="FILE", help="a map file: a new map where FILE does not exist, else a new session "
                   "relocalized in the saved map and saved into it")
    r.add_argument("--localize", action="store_true", help="with --map: localize in the saved map only (FILE unchanged)")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    add_view_options(r)
    r.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    # no RECORDING: the built-in sample, unless a --config or a --set source.type= says what to read
    session = open_session(args.recording, args, default_sample=args.config is None)
    out = Path(args.output) if args.output else default_output_dir()
    print(f"slamkit {__version__}: {session.source_name} source -> {out}")
    view = open_view(args)
    try:
        result = session.run(out, progress=False if args.quiet else None, overwrite=args.overwrite,
                             observers=[view] if view is not None else [], map=args.map, localize=args.localize)
    finally:
        if view is not None:
            close_view(view, args.linger, out)
    for line in result.lines():
        print(line)
    if result.interrupted:
        return EXIT_INTERRUPT
    return EXIT_FAILED if result.mapping_failed else EXIT_OK  # the odometry is kept; the map is not there
