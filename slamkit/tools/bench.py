"""Pipeline benchmark: each (recording, config) in its own process; a table of frames per second, median
and p95 milliseconds per stage, ATE and peak memory. Decoding runs in a reader thread, overlapped with
processing, and is reported apart from it (``decode`` = time to decode, ``decode_wait`` = time the
pipeline waited for it); ``fps`` is frames over the whole run's wall time, ``proc fps`` 1000 / median
processing milliseconds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.errors import SlamkitError
from ..session.result import STAGES as RUN_STAGES
from ..session.result import stats_row

__all__ = ["STAGES", "bench", "run_one"]

STAGES = (*(s for s in RUN_STAGES if s != "relocalization"), "total")


def run_one(recording: Path, config: str | None, overrides: list[str], out: Path) -> tuple[dict[str, Any], float]:
    """``slamkit run`` in a child process (its own peak memory); its stats.json and peak RSS in MB."""
    cmd = [sys.executable, "-m", "slamkit.cli", "run", str(recording), "-o", str(out), "-q"]
    if config:
        cmd += ["--config", config]
    for o in overrides:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SlamkitError(err.strip().splitlines()[-1] if err.strip() else f"exit {status}")
    stats: dict[str, Any] = json.loads((out / "stats.json").read_text())
    return stats, usage.ru_maxrss / 1024.0


def bench(recordings: list[Path], variants: list[tuple[str, str | None, list[str]]],
          echo: Callable[[str], Any] = print) -> list[dict[str, Any]]:
    """One row per (recording, variant: label, config file, overrides), echoed as a Markdown table."""
    rows = []
    header = ["recording", "variant", "frames", "lost", "ATE cm", "ATE odo cm", "fps", "proc fps",
              *[f"{s} ms" for s in STAGES], "p95 total", "keyframe ms", "RSS MB"]
    echo("| " + " | ".join(header) + " |")
    echo("| " + " | ".join("---" for _ in header) + " |")
    with tempfile.TemporaryDirectory() as tmp:
        for rec in recordings:
            for i, (label, cfg, overrides) in enumerate(variants):
                try:
                    stats, rss = run_one(rec, cfg, overrides, Path(tmp) / f"{rec.name}-{i}")
                except SlamkitError as exc:
                    echo(f"| {rec.name} | {label} | failed: {exc} |")
                    continue
                row = {"recording": rec.name, "variant": label, **stats_row(stats, STAGES), "rss_mb": round(rss)}
                row["proc_fps"] = round(1000.0 / row["total_median_ms"], 1)
                rows.append(row)
                vals = [row["recording"], label, row["frames"], row["lost"], row.get("ate_cm"), row.get("ate_odometry_cm"),
                        row["fps"], row["proc_fps"], *[row.get(f"{s}_median_ms", "-") for s in STAGES],
                        row["total_p95_ms"], row.get("keyframe_median_ms", 0.0), row["rss_mb"]]
                echo("| " + " | ".join(str(v) for v in vals) + " |")
    return rows
