"""``slamkit serve``: map the frames robots stream (``slamkit stream``), a run per robot, poses sent back."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError
from ..network.server import Server
from ..network.transport import DEFAULT_ENDPOINT, Credentials, open_zenoh
from ..session.session import Session, finishing
from ._common import EXIT_OK, add_config_options, say


def register(sub: Any) -> None:
    s = sub.add_parser("serve", help="map the frames robots stream to this machine (the server's side)")
    add_config_options(s)
    s.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}: this machine only; "
                        "tcp/0.0.0.0:7447 opens it to the network, see docs/guide/streaming.md)")
    s.add_argument("--output", "-o", default="runs/serve", help="runs go to OUTPUT/ROBOT/ (default runs/serve)")
    s.add_argument("--users", help="accept only robots with a user:password line in this file (Zenoh usrpwd)")
    s.add_argument("--zenoh-config", help="a Zenoh configuration file (JSON5) to start from: TLS, routers")
    s.add_argument("--idle-timeout", type=float, default=300.0, metavar="SECONDS",
                   help="finish a robot's run when it has been away this long (default 300)")
    s.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="stop after this long (default: Ctrl-C)")
    s.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    if args.idle_timeout <= 0 or (args.duration is not None and args.duration <= 0):
        raise ConfigError("--idle-timeout and --duration must be positive")
    config = Session.open(None, config=args.config, overrides=args.set).config  # errors now, not per robot
    # a Zenoh file that says where to listen (TLS) is kept as it is unless --listen is given
    listen = [args.listen or DEFAULT_ENDPOINT] if args.listen or not args.zenoh_config else None
    z = open_zenoh("peer", listen=listen,
                   credentials=Credentials.for_server(args.users), config_file=args.zenoh_config)
    server = Server(z, config, Path(args.output), log=say, idle_timeout_s=args.idle_timeout)
    where = listen[0] if listen else f"the endpoints of {args.zenoh_config}"
    say(f"slamkit serve: listening on {where}, runs into {args.output}/ROBOT "
        f"(Ctrl-C to stop){'; robots need a user and password' if args.users else ''}")
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        say("slamkit serve: stopping: finishing every robot's run")
    finally:
        with finishing():  # a second Ctrl-C waits for the runs' outputs
            server.close()
            z.close()
    return EXIT_OK
