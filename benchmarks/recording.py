#!/usr/bin/env python3
"""Record and replay throughput (frames per second) and bytes per frame for 640x480 RGB-D, per encoding.

Frames come from a real TUM excerpt in ../shared/data when present (realistic compressibility), else from
the synthetic scene. Replay is timed as the mcap source decodes frames (what the pipeline waits for).

    python benchmarks/recording.py [--frames 60] [--write docs/benchmarks/recording.md]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from _tables import Tables

from slamkit.core.types import readable
from slamkit.io.mcap_format import McapRecorder
from slamkit.session.session import Session
from slamkit.testing import resolve

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tum_fr1_xyz_head150"

ABOUT = """Frames of a real TUM excerpt (realistic compressibility) written to MCAP in each colour and depth encoding,
then read back by the mcap source (what the pipeline waits for): frames per second both ways, bytes per frame."""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    echo = Tables("Recording and replay", ABOUT, args.write)
    if (SHARED / "rgb.txt").exists():
        src, label = Session.open(SHARED).source(), SHARED.name
    else:
        src, label = resolve(["source.type=synthetic", f"source.n_frames={args.frames}"]).build_source(), "synthetic"
    frames = []
    for f in readable(src.frames()):
        frames.append(f)
        if len(frames) >= args.frames:
            break
    echo(f"{len(frames)} frames of {label}, {frames[0].camera.width}x{frames[0].camera.height}")
    echo("")
    echo("| colour | depth | record fps | replay fps | KB/frame (file) | colour KB | depth KB |")
    echo("| --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for color in ("jpeg", "png"):
            for depth in ("png", "raw"):
                path = Path(tmp) / f"{color}_{depth}.mcap"
                t0 = time.perf_counter()
                rec = McapRecorder(path, color_format=color, depth_format=depth)
                for f in frames:
                    rec.write_frame(f)
                rec.close()
                t_rec = time.perf_counter() - t0
                t0 = time.perf_counter()
                n = sum(1 for _ in Session.open(path).source().frames())
                t_play = time.perf_counter() - t0
                size = path.stat().st_size / len(frames) / 1024
                echo(f"| {color} | {depth} | {len(frames) / t_rec:.0f} | {n / t_play:.0f} | {size:.0f} | "
                     f"{rec.bytes_color / len(frames) / 1024:.0f} | {rec.bytes_depth / len(frames) / 1024:.0f} |")
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
