"""What a live view costs a run: milliseconds per frame on the run's own thread (the tracker, the mapper's
hand-over, decoding excluded) with no view, with a Foxglove server and no client, with a connected client (in a
process of its own) that subscribes to every channel, and with Rerun writing a file; the time the run's thread spends handing a frame to
the view, the view thread's publishing time, and frames the view dropped.

    python benchmarks/view.py --write docs/benchmarks/view.md
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _tables import Tables

import slamkit
from slamkit.testing import foxglove_subscribe
from slamkit.view import LiveView, open_backend

ROOT = Path(__file__).resolve().parents[1]


def _client(port: int, stop: Any, counts: Any) -> None:
    """A Foxglove client in a process of its own, as Foxglove is: subscribes to every channel and counts bytes."""

    def count(_channel: dict[str, Any], payload: bytes) -> None:
        counts["messages"] += 1
        counts["bytes"] += len(payload)

    foxglove_subscribe(port, stop, count)


def run_case(session: slamkit.Session, case: str, tmp: Path) -> dict[str, Any]:
    ctx = multiprocessing.get_context("spawn")
    view, stop, counts, client = None, ctx.Event(), ctx.Manager().dict(messages=0, bytes=0), None
    if case != "no view":
        kind = "rerun" if case.startswith("rerun") else "foxglove"
        backend = open_backend(kind, port=0, save=str(tmp / f"{len(list(tmp.iterdir()))}.rrd") if kind == "rerun" else None)
        if case == "foxglove, a client":
            client = ctx.Process(target=_client, args=(backend.port, stop, counts), daemon=True)
            client.start()
            time.sleep(3.0)  # the client has started and subscribed
        view = LiveView(backend, queue=64 if kind == "rerun" else 8)
    out = tmp / f"{case.replace(' ', '_').replace(',', '')}{len(list(tmp.iterdir()))}"
    result = session.run(out, observers=[view] if view else [])
    row = {"total": result.stats["stage_ms"]["total"]["median"], "p95": result.stats["stage_ms"]["total"]["p95"],
           "fps": result.fps}
    if view is not None:
        view.drain()
        view.close()
        row.update(view.counts())
    stop.set()
    if client is not None:
        client.join(timeout=10)
        row["client_mb"] = counts["bytes"] / 1e6
    return row


def _f(row: dict[str, Any], key: str, fmt: str = ".2f") -> str:
    return "-" if row.get(key) is None else format(row[key], fmt)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", type=Path, default=ROOT.parent / "shared" / "data" / "tum_fr1_xyz_head150")
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    recording = args.recording if args.recording.exists() else None
    session = slamkit.Session.open(recording or slamkit.open_recording(), overrides=["pipeline.progress=false"])
    echo = Tables("What a live view costs", f"`slamkit run {recording.name if recording else '(the sample)'}` with "
                  "and without `--view`, the default pipeline, in one process (each case twice, interleaved, "
                  "after a run that warms the caches). ms per frame: the run's processing of a frame (`total` in stats.json), median "
                  "and p95; hand-over: what the run's thread then spends giving the frame to the view (the view's "
                  "whole cost on the frame path); publishing happens in the view's thread, beside the run, and "
                  "shows in ms per frame only through the cores it shares; frames/s: the whole run.", args.write)
    echo("| view | ms per frame p50 | p95 | frames/s | hand-over ms p50 | publish ms p50 (view thread) | dropped "
         "| client received MB |")
    echo("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        # twice over, interleaved: the difference between two rows is only real where it exceeds the spread of one
        cases = ("no view", "foxglove, no client", "foxglove, a client", "rerun --save")
        run_case(session, "no view", Path(tmp))  # warms the caches; not shown
        for case in (*cases, *cases):
            r = run_case(session, case, Path(tmp))
            echo(f"| {case} | {r['total']:.1f} | {r['p95']:.1f} | {r['fps']:.1f} | {_f(r, 'handover_ms_median', '.3f')} "
                 f"| {_f(r, 'publish_ms_median')} | {r.get('dropped', '-')} | {_f(r, 'client_mb', '.1f')} |")
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
