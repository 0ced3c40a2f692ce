"""``slamkit stream``: send a source's frames to a ``slamkit serve`` over Zenoh, and print the poses it returns."""

from __future__ import annotations

import argparse
import itertools
import json
import os
from typing import Any

from ..core.errors import ConfigError
from ..network.robot import Streamer, StreamOptions
from ..network.transport import DEFAULT_ENDPOINT, Credentials, open_zenoh
from ..network.wire import check_robot_name
from ._common import EXIT_FAILED, EXIT_OK, add_config_options, open_session, say


def register(sub: Any) -> None:
    s = sub.add_parser("stream", help="stream a source's frames to a slamkit serve (the robot's side)")
    s.add_argument("recording", nargs="?", help="the source: a recording, a TUM folder, or source.type=openni2 ...")
    add_config_options(s, "YAML whose source section says what to read")
    s.add_argument("--to", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                   help=f"the server's Zenoh endpoint (default {DEFAULT_ENDPOINT}; tls/HOST:PORT with --zenoh-config)")
    s.add_argument("--robot", required=True, help="this robot's name (letters, digits, '_', '-'): its folder on the server")
    s.add_argument("--color", choices=["zstd", "png", "jpeg"], default="zstd",
                   help="colour encoding: zstd (default) and png are lossless (the server's run equals an offline run), "
                        "zstd several times faster to encode and decode, png smaller; jpeg at quality 90 makes a frame "
                        "several times smaller again (docs/benchmarks/network.md)")
    s.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality, 1-100 (default 90)")
    s.add_argument("--depth", choices=["zstd", "png"], default="zstd",
                   help="depth encoding, both lossless (default zstd: faster, about the same size)")
    s.add_argument("--reliable", action="store_true",
                   help="drop no frame: wait for the server when it is slow or away (uploads, tests)")
    s.add_argument("--rate", type=float, default=1.0,
                   help="pace a recording at this multiple of its own rate (default 1; 0: as fast as the server takes)")
    s.add_argument("--window", type=int, default=4, help="frames sent ahead of their poses (default 4)")
    s.add_argument("--buffer", type=float, default=2.0, metavar="SECONDS",
                   help="while the server is away, keep this many seconds of frames, then drop the oldest (live mode)")
    s.add_argument("--timeout", type=float, default=5.0, help="seconds to reach the server at the start (default 5)")
    s.add_argument("--user", help="Zenoh user name (the password from --password-file or SLAMKIT_PASSWORD); a server "
                   "with --users lets a user stream only as the robot of its name")
    s.add_argument("--password-file", help="a file holding the password")
    s.add_argument("--zenoh-config", help="a Zenoh configuration file (JSON5) to start from: TLS, routers")
    s.add_argument("--report", help="write what the stream counted (JSON) to this file")
    s.add_argument("--quiet", "-q", action="store_true", help="no status lines")
    s.set_defaults(func=main)


def _options(args: argparse.Namespace) -> StreamOptions:
    if not 1 <= args.jpeg_quality <= 100:
        raise ConfigError(f"--jpeg-quality {args.jpeg_quality}: give 1 to 100")
    if args.window < 1:
        raise ConfigError(f"--window {args.window}: give 1 or more")
    if not (args.rate >= 0 and args.buffer >= 0 and args.timeout > 0):
        raise ConfigError("--rate and --buffer must be >= 0, --timeout > 0")
    if args.user is not None and args.user != args.robot:
        raise ConfigError(f"--user {args.user} --robot {args.robot}: a server with users lets user {args.user} stream "
                          f"only as robot {args.user} (its access control drops anything else): give --robot {args.user}")
    return StreamOptions(check_robot_name(args.robot), args.color, args.depth, args.jpeg_quality, args.reliable,
                         args.rate, args.window, args.buffer)


def main(args: argparse.Namespace) -> int:
    options = _options(args)
    session = open_session(args.recording, args, default_sample=args.config is None)
    credentials = Credentials.for_robot(args.user, args.password_file, os.environ.get("SLAMKIT_PASSWORD"))
    z = open_zenoh("client", connect=[args.to], credentials=credentials, config_file=args.zenoh_config,
                   timeout_s=args.timeout)
    log = (lambda line: None) if args.quiet else say
    source = session.source()
    text = f"{session.source_name} {session.recording.name if session.recording else ''}".strip()
    choice = source.camera_choice
    guessed = choice.origin if choice is not None and choice.guessed else None
    streamer = Streamer(z, options, text, log, guessed=guessed)
    say(f"{options.robot}: {text} -> {args.to} ({'reliable' if options.reliable else 'live'}, colour "
        f"{options.color}, depth {options.depth})")
    if guessed is not None:
        say(f"{options.robot}: warning: the camera is a guess ({guessed}); the server is told so. Give the recording "
            "a camera.yaml, or --set source.camera=FILE (docs/guide/own-data.md)")
    try:
        report = streamer.run(itertools.islice(source.frames(), session.config.pipeline.max_frames), source.live)
    finally:
        source.close()
        streamer.close()
        z.close()
    r = report.as_dict()
    p50, p95 = r["latency_p50_ms"], r["latency_p95_ms"]
    say(f"{options.robot}: {report.sent} frames sent ({report.resent} again), {report.answered} poses back "
        f"({report.tracked} tracked, {report.lost} lost), {report.dropped} dropped "
        f"({report.dropped_buffer} while the server was away, {report.dropped_latest} to keep up), "
        f"{report.unanswered} unanswered" + (f"; latency p50 {p50:.0f} ms, p95 {p95:.0f} ms" if p50 else ""))
    if report.final is not None:
        say(f"{options.robot}: the server wrote {report.final['run']}")
    if args.report:
        with open(args.report, "w", encoding="utf-8") as fh:
            json.dump(r, fh, indent=1)
    return EXIT_OK if report.final is not None and (report.unanswered == 0 or not options.reliable) else EXIT_FAILED
