"""The ``slamkit`` command line, one module per command. Known errors become one line and a non-zero exit
(``--debug`` for the traceback)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import traceback
from collections.abc import Sequence

from .._version import __version__
from ..core.errors import SlamkitError
from . import bench, calibrate, compare, evaluate, measure, plugins, record, relpose, run, serve, stream, view, vocabulary
from ._common import EXIT_INTERRUPT, EXIT_USER

__all__ = ["build_parser", "main"]

COMMANDS = (run, record, evaluate, compare, bench, calibrate, relpose, measure, stream, serve, view, vocabulary, plugins)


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
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = p.add_subparsers(dest="command")
    for command in COMMANDS:
        command.register(sub)
    return p


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM ends a command as Ctrl-C does: a run keeps what it computed


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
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
        return EXIT_USER
    except KeyboardInterrupt:
        print("slamkit: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
