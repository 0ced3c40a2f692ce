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
from pathlib import Path
from typing import Any

from .run import STAGES as RUN_STAGES

__all__ = ["STAGES", "bench", "run_one"]

STAGES = (*(s for s in RUN_STAGES if s != "relocalization"), "total")


def run_one(recording: Path, config: str | None, overrides: list[str], out: Path) -> tuple[dict[str, Any], float]:
    cmd = [sys.executable, "-m", "slamkit.cli", "run", str(recording), "-o", str(out), "-q"]
    if config:
        cmd += ["--config", config]
    for o in overrides:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(err.strip().splitlines()[-1] if err.strip() else f"exit {status}")
    return json.loads((out / "stats.json").read_text()), usage.ru_maxrss / 1024.0


def bench(recordings: list[Path], variants: list[tuple[str, str | None, list[str]]], echo: Any = print) -> list[dict[str, Any]]:
    rows = []
    header = ["recording", "variant", "frames", "lost", "ATE cm", "ATE odo cm", "fps", "proc fps",
              *[f"{s} ms" for s in STAGES], "p95 total", "keyframe ms", "RSS MB"]
    echo("| " + " | ".join(header) + " |")
    echo("| " + " | ".join("---" for _ in header) + " |")
    with tempfile.TemporaryDirectory() as tmp:
        for rec in recordings:
            for i, (label, cfg, overrides) in enumerate(variants):
                out = Path(tmp) / f"{rec.name}-{i}"
                try:
                    stats, rss = run_one(rec, cfg, overrides, out)
                except RuntimeError as exc:
                    echo(f"| {rec.name} | {label} | failed: {exc} |")
                    continue
                ev = stats.get("evaluation") or {}
                sm = stats["stage_ms"]
                kf = (stats.get("mapping") or {}).get("keyframe_ms") or {}
                row = {
                    "recording": rec.name, "variant": label, "frames": stats["frames"], "lost": stats["lost"],
                    "ate_cm": round(ev["ate"]["rmse_m"] * 100, 2) if "ate" in ev else None,
                    "ate_odometry_cm": round(ev["ate_odometry"]["rmse_m"] * 100, 2) if "ate_odometry" in ev else None,
                    "fps": stats["fps"], "proc_fps": round(1000.0 / sm["total"]["median"], 1),
                    **{f"{s}_ms": round(sm[s]["median"], 1) if s in sm else None for s in STAGES},
                    "total_p95_ms": round(sm["total"]["p95"], 1), "keyframe_ms": round(kf.get("median", 0.0), 1),
                    "rss_mb": round(rss, 0),
                }
                rows.append(row)
                vals = [row["recording"], label, row["frames"], row["lost"], row["ate_cm"], row["ate_odometry_cm"],
                        row["fps"], row["proc_fps"], *[row[f"{s}_ms"] if row[f"{s}_ms"] is not None else "-" for s in STAGES],
                        row["total_p95_ms"], row["keyframe_ms"], row["rss_mb"]]
                echo("| " + " | ".join(str(v) for v in vals) + " |")
    return rows
