"""The --view options of ``slamkit run`` and ``slamkit view``: open a live view, and keep it serving after the run."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ..core.errors import ConfigError
from ..io.files import replacing
from ..view import LiveView, ViewBackend, open_backend
from ._common import say


def add_view_options(p: argparse.ArgumentParser, default: str | None = None) -> None:
    p.add_argument("--view", choices=["foxglove", "rerun"], default=default,
                   help="watch the run live: a Foxglove WebSocket server, or Rerun (docs/guide/viewing.md)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the view serves on (default 127.0.0.1: this machine only; 0.0.0.0: every interface)")
    p.add_argument("--port", type=int, default=None,
                   help="Foxglove's WebSocket port (default 8765), or Rerun's web viewer port (default 9090; its data "
                        "on the next port)")
    p.add_argument("--serve", action="store_true", help="rerun: serve the web viewer instead of spawning the viewer")
    p.add_argument("--save", metavar="FILE.rrd", help="rerun: write the recording to a file (headless)")
    p.add_argument("--linger", type=float, default=None, metavar="SECONDS",
                   help="after the run, keep serving the final state this long (default: until Ctrl-C; "
                        "0 with --save)")


def open_backend_of(args: argparse.Namespace) -> ViewBackend:
    if args.view == "foxglove" and (args.save or args.serve):
        raise ConfigError("--save and --serve are Rerun's: use --view rerun")
    if args.linger is not None and args.linger < 0:
        raise ConfigError(f"--linger {args.linger}: give 0 or more seconds")
    backend: ViewBackend = open_backend(args.view, args.host, args.port, args.serve, args.save)
    say(f"view: {backend.where()}")
    return backend


def open_view(args: argparse.Namespace) -> LiveView | None:
    if args.view is None:
        if args.save or args.serve:
            raise ConfigError("--save and --serve go with --view rerun")
        return None
    backend = open_backend_of(args)
    # a file keeps every frame unless writing falls far behind; a live viewer gets the newest
    return LiveView(backend, queue=64 if args.save else 8)


def linger(backend: ViewBackend, seconds: float | None) -> None:
    """Keep serving the final state ``seconds`` (None: until Ctrl-C; a saved file: not at all)."""
    wait = (0.0 if not backend.serving() else None) if seconds is None else seconds
    if wait is not None and wait <= 0:
        return
    say(f"view: serving the final state {'until Ctrl-C' if wait is None else f'for {wait:g} s'}")
    try:
        deadline = None if wait is None else time.monotonic() + wait
        while deadline is None or time.monotonic() < deadline:
            backend.republish()  # for a client that connects now
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())) if deadline else 1.0)
    except KeyboardInterrupt:
        pass


def close_view(view: LiveView, seconds: float | None, run_dir: Path | None) -> None:
    """Publish what is queued, linger, then record what the view cost in the run's stats.json."""
    view.drain()
    linger(view.backend, seconds)
    view.close()
    stats_file = run_dir / "stats.json" if run_dir is not None else None
    if stats_file is not None and stats_file.is_file():
        stats = json.loads(stats_file.read_text(encoding="utf-8"))
        stats["view"] = view.counts()
        with replacing(stats_file) as tmp:  # as the run writes it: whole, or the previous one
            tmp.write_text(json.dumps(stats, indent=1), encoding="utf-8")
