"""Pipeline benchmark: each (recording, config) in its own process; a table of frames per second, median
and p95 milliseconds per stage, ATE and peak memory. Decoding runs in a reader thread, overlapped with
processing, and is reported apart from it (``decode`` = time to decode, ``decode_wait`` = time the
pipeline waited for it); ``fps`` is frames over the whole run's wall time, ``proc fps`` 1000 / median
processing milliseconds. Where the time went on the machine: the cores the run kept busy (its process's CPU time
over its wall time: 1.6 is one core and most of another) and each core's use while it ran (busy share of every
core, the run's and anything else's, from psutil)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.errors import SlamkitError
from ..session.result import STAGES as RUN_STAGES
from ..session.result import stats_row

__all__ = ["STAGES", "bench", "run_one"]

STAGES = (*(s for s in RUN_STAGES if s != "relocalization"), "total")


def run_one(recording: Path, config: str | None, overrides: list[str], out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``slamkit run`` in a child process (its own peak memory); its stats.json, and what it used: peak RSS in MB,
    the cores it kept busy, each core's busy percentage while it ran."""
    import psutil
    cmd = [sys.executable, "-m", "slamkit.cli", "run", str(recording), "-o", str(out), "-q"]
    if config:
        cmd += ["--config", config]
    for o in overrides:
        cmd += ["--set", o]
    before, t0 = psutil.cpu_times(percpu=True), time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    cores = [_busy(a) - _busy(b) for a, b in zip(psutil.cpu_times(percpu=True), before)]
    spent = [sum(a) - sum(b) for a, b in zip(psutil.cpu_times(percpu=True), before)]
    err = proc.stderr.read() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SlamkitError(err.strip().splitlines()[-1] if err.strip() else f"exit {status}")
    stats: dict[str, Any] = json.loads((out / "stats.json").read_text())
    return stats, {"rss_mb": round(usage.ru_maxrss / 1024.0), "cores": round((usage.ru_utime + usage.ru_stime) / wall, 2),
                   "core_pct": [round(100 * b / max(t, 1e-9)) for b, t in zip(cores, spent)]}


def _latency(row: dict[str, Any]) -> str:
    """The depth latency a run estimated before it started, and the seconds that took ("-": none estimated)."""
    if "latency_estimate_s" not in row:
        return "-"
    applied = row["depth_latency_ms"]
    return f"{'not determined' if applied is None else f'{applied:+.1f}'} ({row['latency_estimate_s']} s)"


def _busy(t: Any) -> float:
    """A core's busy seconds in psutil's cpu_times (all but idle and I/O wait)."""
    return float(sum(t) - t.idle - getattr(t, "iowait", 0.0))


def bench(recordings: list[Path], variants: list[tuple[str, str | None, list[str]]],
          echo: Callable[[str], Any] = print) -> list[dict[str, Any]]:
    """One row per (recording, variant: label, config file, overrides), echoed as a Markdown table."""
    rows = []
    header = ["recording", "variant", "frames", "lost", "ATE cm", "ATE odo cm", "fps", "proc fps",
              *[f"{s} ms" for s in STAGES], "p95 total", "keyframe ms", "depth latency ms (estimated in s)", "RSS MB",
              "cores used", "each core %"]
    echo("| " + " | ".join(header) + " |")
    echo("| " + " | ".join("---" for _ in header) + " |")
    with tempfile.TemporaryDirectory() as tmp:
        for rec in recordings:
            for i, (label, cfg, overrides) in enumerate(variants):
                try:
                    stats, used = run_one(rec, cfg, overrides, Path(tmp) / f"{rec.name}-{i}")
                except SlamkitError as exc:
                    echo(f"| {rec.name} | {label} | failed: {exc} |")
                    continue
                row = {"recording": rec.name, "variant": label, **stats_row(stats, STAGES), **used}
                row["proc_fps"] = round(1000.0 / row["total_median_ms"], 1)
                rows.append(row)
                vals = [row["recording"], label, row["frames"], row["lost"], row.get("ate_cm"), row.get("ate_odometry_cm"),
                        row["fps"], row["proc_fps"], *[row.get(f"{s}_median_ms", "-") for s in STAGES],
                        row["total_p95_ms"], row.get("keyframe_median_ms", 0.0), _latency(row), row["rss_mb"],
                        row["cores"], "/".join(str(c) for c in row["core_pct"])]
                echo("| " + " | ".join(str(v) for v in vals) + " |")
    return rows
