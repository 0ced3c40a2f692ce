"""The ``slamkit`` command line, one module per command. Known errors become one line and a non-zero exit
(``--debug`` for the traceback)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import traceback
from collections.abc import Sequence
from typing import Any

from .._version import __version__
from ..core.errors import MappingError, SlamkitError
from ..core.logs import PipeTolerantStdout, console_logging, parse_level
from ..session.session import TERMINATING
from . import (
    bench,
    calibrate,
    compare,
    evaluate,
    map,
    measure,
    plugins,
    record,
    relpose,
    run,
    serve,
    stream,
    view,
    vocabulary,
)
from ._common import EXIT_FAILED, EXIT_INTERRUPT, EXIT_USER

__all__ = ["build_parser", "main"]

COMMANDS = (run, map, record, evaluate, compare, bench, calibrate, relpose, measure, stream, serve, view, vocabulary,
            plugins)


def _version_text() -> str:
    from importlib.metadata import PackageNotFoundError, version

    parts = [f"slamkit {__version__}"]
    for mod, dist in (("cv2", "opencv-python-headless"), ("gtsam", "gtsam"), ("small_gicp", "small-gicp"),
                      ("kiss_icp", "kiss-icp"), ("numpy", "numpy")):
        __import__(mod)  # proves the native library loads
        try:
            parts.append(f"{dist} {version(dist)}")
        except PackageNotFoundError:
            parts.append(f"{dist} (version unknown)")
    return ", ".join(parts)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="slamkit", description="RGB-D mapping without odometry.")
    p.add_argument("--version", action="store_true", help="print versions (and check native libraries load)")
    _add_logging_options(p, default=False)
    sub = p.add_subparsers(dest="command")
    for command in COMMANDS:
        command.register(sub)
    for command_parser in sub.choices.values():  # `slamkit run -v ...` as well as `slamkit -v run ...`
        _add_logging_options(command_parser, default=True)
    return p


def _add_logging_options(p: argparse.ArgumentParser, default: bool) -> None:
    """The console's options; a command's copies leave the top-level values alone unless given."""
    keep: dict[str, Any] = {"default": argparse.SUPPRESS} if default else {}
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors on the console (run.log always "
                   "has them)", **keep)
    p.add_argument("--log-level", type=_level, metavar="LEVEL", help="what the console shows: debug, info (default), "
                   "warning or error; a run's run.log has info and up", **(keep or {"default": "info"}))
    p.add_argument("--verbose", "-v", action="store_const", const="debug", dest="log_level",
                   help="the same as --log-level debug", **keep)


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM and SIGHUP end a command as Ctrl-C does: a run keeps what it computed


def _level(text: str) -> str:
    try:
        parse_level(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        for sig in TERMINATING:
            signal.signal(sig, _terminate)
    stdout, sys.stdout = sys.stdout, PipeTolerantStdout(sys.stdout)
    try:
        with console_logging(parse_level(args.log_level)):
            return _command(parser, args)
    finally:
        sys.stdout = stdout


def _command(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    try:
        if args.version:
            print(_version_text())
            return 0
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USER
        return int(args.func(args))
    except SlamkitError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"slamkit: error: {exc}", file=sys.stderr)
        # a failed map: the run went, and what it computed is on disk; anything else is the input's or the config's
        return EXIT_FAILED if isinstance(exc, MappingError) else EXIT_USER
    except KeyboardInterrupt:
        print("slamkit: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except BrokenPipeError:  # stderr closed as well: nothing is left to say it to
        return 0
