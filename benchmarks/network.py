"""Robot-to-server streaming on loopback (slamkit stream / slamkit serve over Zenoh): bytes per frame and bandwidth
per encoding, and, with one and two robots streaming a real recording at its own rate, the latency from reading a
frame to its pose coming back, frames dropped, and the frames per second the server kept per robot.

    python benchmarks/network.py --write docs/benchmarks/network.md
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _tables import Tables

import slamkit
from slamkit.network.wire import decode_frame, encode_frame, read_header

ROOT = Path(__file__).resolve().parents[1]
SLAMKIT = [sys.executable, "-m", "slamkit.cli"]
ENCODINGS = [("zstd", "zstd", 90), ("png", "png", 90), ("png", "zstd", 90), ("jpeg", "png", 90), ("jpeg", "zstd", 90),
             ("jpeg", "zstd", 75)]


def encoding_table(echo: Tables, frames: list[slamkit.RGBDFrame], fps: float) -> None:
    w, h = frames[0].camera.width, frames[0].camera.height
    echo(f"| colour | depth | KB per frame | MB/s at {fps:g} fps | encode ms p50 | decode ms p50 |")
    echo("|---|---|---|---|---|---|")
    for color, depth, quality in ENCODINGS:
        sizes, enc, dec = [], [], []
        for f in frames:
            t0 = time.perf_counter()
            payload = encode_frame(f, "bench", 0, 0.0, color, depth, quality)  # type: ignore[arg-type]
            t1 = time.perf_counter()
            decode_frame(payload, read_header(payload), f.camera)
            dec.append((time.perf_counter() - t1) * 1e3)
            enc.append((t1 - t0) * 1e3)
            sizes.append(len(payload))
        kb = float(np.median(sizes)) / 1024
        name = f"jpeg {quality}" if color == "jpeg" else color
        echo(f"| {name} | {depth} | {kb:.0f} | {kb * 1024 * fps / 1e6:.1f} | {np.median(enc):.1f} | {np.median(dec):.1f} |")
    echo(f"\n{len(frames)} frames of {w}x{h}; raw frames (BGR + 16-bit depth) are {w * h * 5 / 1024:.0f} KB.\n")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stream_rows(echo: Tables, recording: Path, tmp: Path) -> None:
    echo("| robots | mode | colour | depth | latency p50 ms | latency p95 ms | dropped | skipped by the server | server "
         "frames/s per robot | server ms per frame p50 |")
    echo("|---|---|---|---|---|---|---|---|---|---|")
    cases = [(1, "live", "zstd", "zstd"), (1, "live", "png", "png"), (1, "live", "jpeg", "zstd"),
             (2, "live", "zstd", "zstd"), (2, "live", "png", "png"), (2, "live", "jpeg", "zstd"),
             (1, "reliable", "zstd", "zstd"), (2, "reliable", "zstd", "zstd")]
    for n, mode, color, depth in cases:
        port, out = _port(), tmp / f"{n}{mode}{color}{depth}"
        server = subprocess.Popen([*SLAMKIT, "serve", "--listen", f"tcp/127.0.0.1:{port}", "-o", str(out)],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert server.stdout is not None and "listening" in server.stdout.readline()
        extra = ["--reliable", "--rate", "0"] if mode == "reliable" else []
        robots = [subprocess.Popen([*SLAMKIT, "stream", str(recording), "--to", f"tcp/127.0.0.1:{port}", "--robot",
                                    f"r{i}", "--color", color, "--depth", depth, "-q", "--report", str(tmp / f"r{i}.json"), *extra],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(n)]
        for r in robots:
            r.wait(timeout=600)
        server.send_signal(signal.SIGINT)
        server.communicate(timeout=120)
        reports = [json.loads((tmp / f"r{i}.json").read_text()) for i in range(n)]
        stats = [json.loads((out / f"r{i}" / "stats.json").read_text()) for i in range(n)]
        p50 = np.mean([r["latency_p50_ms"] for r in reports])
        p95 = np.max([r["latency_p95_ms"] for r in reports])
        dropped = sum(r["dropped"] + r["unanswered"] for r in reports)
        skipped = sum(r.get("skipped", 0) for r in reports)
        rate = np.mean([s["fps"] for s in stats])  # from a robot's first frame to its end
        ms = np.mean([s["stage_ms"]["total"]["median"] for s in stats])
        echo(f"| {n} | {mode} | {color} | {depth} | {p50:.0f} | {p95:.0f} | {dropped} | {skipped} | {rate:.1f} | {ms:.1f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", type=Path, default=ROOT.parent / "shared" / "data" / "tum_fr1_xyz_head150")
    ap.add_argument("--frames", type=int, default=60, help="frames for the encoding table")
    ap.add_argument("--write", type=Path, help="also write the tables as a dated Markdown page")
    args = ap.parse_args()
    recording = args.recording if args.recording.exists() else None
    session = slamkit.Session.open(recording or slamkit.open_recording())
    frames = list(session.frames(limit=args.frames, depth_model=False))
    echo = Tables("Streaming to a server", f"`slamkit stream {recording.name if recording else '(the sample)'} "
                  "--to tcp/127.0.0.1:PORT --robot rN` into one `slamkit serve` on this machine, the default "
                  "pipeline; live: paced at the recording's rate (30 frames/s), reliable: as fast as the server "
                  "takes them (`--reliable --rate 0`). Latency: from the robot reading a frame to its pose coming "
                  "back. Dropped: frames the robot dropped to keep up or never got a pose for; skipped: frames a server that "
                  "had fallen behind answered without tracking, a newer one of the stream waiting. The robots and the server share "
                  "this machine's cores, as they would not on a robot and a server.", args.write)
    encoding_table(echo, frames, 30.0)
    with tempfile.TemporaryDirectory() as tmp:
        stream_rows(echo, recording or Path(session.recording.path if session.recording else "."), Path(tmp))
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
