"""``slamkit serve``: map the frames robots stream (``slamkit stream``), a run per robot, poses sent back."""

from __future__ import annotations

import argparse
import ipaddress
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError
from ..network.server import MAX_MESSAGE_BYTES, Server
from ..network.transport import DEFAULT_ENDPOINT, Credentials, config_endpoints, open_zenoh
from ..session.session import Session, finishing, single_threaded_blas
from ..session.shared import SharedMap
from ..view import LiveView, open_backend
from ._common import EXIT_OK, add_config_options, say


def register(sub: Any) -> None:
    s = sub.add_parser("serve", help="map the frames robots stream to this machine (the server's side)")
    add_config_options(s)
    s.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}: this machine only; "
                        "tcp/0.0.0.0:7447 opens it to the network, see docs/guide/streaming.md)")
    s.add_argument("--output", "-o", default="runs/serve", help="runs go to OUTPUT/ROBOT/ (default runs/serve)")
    s.add_argument("--users", help="accept only robots with a user:password line in this file (Zenoh usrpwd); each "
                   "user streams as the robot of its name and reaches only that robot's keys (Zenoh access control)")
    s.add_argument("--insecure", action="store_true", help="listen beyond this machine without --users: any host that "
                   "reaches the port may stream as any robot and read every robot's frames and poses")
    s.add_argument("--zenoh-config", help="a Zenoh configuration file (JSON5) to start from: TLS, routers")
    s.add_argument("--idle-timeout", type=float, default=300.0, metavar="SECONDS",
                   help="finish a robot's run when it has been away this long (default 300)")
    s.add_argument("--max-robots", type=int, default=32, metavar="N",
                   help="robots served at once (default 32): a new robot beyond them is refused until one has been "
                        "quiet 30 s after its run ended")
    s.add_argument("--map", metavar="FILE", help="one map for every robot: each relocalizes in FILE (made where it does "
                   "not exist) and extends it; their poses come back in its frame (docs/guide/maps.md)")
    s.add_argument("--localize", action="store_true", help="with --map: the robots only localize in FILE, which is "
                   "left as it was")
    s.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="stop after this long (default: Ctrl-C)")
    s.add_argument("--view", choices=["foxglove", "rerun"], help="watch each robot's run: Foxglove on --view-port + "
                   "k for the k-th robot, or Rerun (--save DIR: a NAME.rrd per robot)")
    s.add_argument("--view-host", default="127.0.0.1", help="address the views serve on (default 127.0.0.1)")
    s.add_argument("--view-port", type=int, default=8765, help="the first robot's Foxglove port (default 8765)")
    s.add_argument("--save", metavar="DIR", help="rerun: write each robot's recording to DIR/NAME.rrd")
    s.set_defaults(func=main)


def _views(args: argparse.Namespace) -> Callable[[str], LiveView] | None:
    """A live view per robot, as robots arrive."""
    if args.view is None:
        return None
    if args.view == "rerun" and not args.save:
        raise ConfigError("slamkit serve --view rerun needs --save DIR (a recording per robot)")
    robots: list[str] = []

    def make(name: str) -> LiveView:
        if name not in robots:
            robots.append(name)
        if args.view == "foxglove":
            backend = open_backend("foxglove", args.view_host, args.view_port + robots.index(name))
        else:
            Path(args.save).mkdir(parents=True, exist_ok=True)
            backend = open_backend("rerun", save=str(Path(args.save) / f"{name}.rrd"))
        say(f"{name}: view: {backend.where()}")
        return LiveView(backend, queue=8 if args.view == "foxglove" else 64)
    return make


def _loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint (``tcp/HOST:PORT``, ``[::1]`` in brackets) listens on this machine only."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = address.rsplit(":", 1)[0].strip("[]")
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def main(args: argparse.Namespace) -> int:
    if args.idle_timeout <= 0 or (args.duration is not None and args.duration <= 0) or args.max_robots < 1:
        raise ConfigError("--idle-timeout, --duration and --max-robots must be positive")
    if args.localize and args.map is None:
        raise ConfigError("--localize needs a map file to localize in (--map FILE)")
    config = Session.open(None, config=args.config, overrides=args.set).config  # errors now, not per robot
    # a Zenoh file that says where to listen (TLS) is kept as it is unless --listen is given
    listen = [args.listen or DEFAULT_ENDPOINT] if args.listen or not args.zenoh_config else None
    open_to = [e for e in (listen or config_endpoints(args.zenoh_config, "listen")) if not _loopback(e)]
    if open_to and args.users is None and not args.insecure:
        raise ConfigError(f"listening on {open_to[0]} opens the server beyond this machine without --users: anyone "
                          "who reaches it could stream as any robot and read every robot's data. Give --users FILE "
                          "(docs/guide/streaming.md), or --insecure on a network you trust")
    views = _views(args)
    shared = None
    if args.map is not None:  # opened (and loaded) before the network, so that a bad file is one line, now
        shared = SharedMap(config, args.map, Path(args.output) / "map", localize=args.localize)
        if not shared.map.saved:  # (a saved map's keyframes are said as they are loaded)
            say(f"map {args.map}: a new map")
        if args.localize:
            say(f"map {args.map}: the robots only localize in it; the file is not written")
    try:
        z = open_zenoh("peer", listen=listen, credentials=Credentials.for_server(args.users),
                       config_file=args.zenoh_config, max_message_bytes=MAX_MESSAGE_BYTES)
    except BaseException:
        if shared is not None:
            shared.close()
        raise
    server = Server(z, config, Path(args.output), log=say, idle_timeout_s=args.idle_timeout, make_view=views,
                    max_robots=args.max_robots, map=shared)
    where = listen[0] if listen else f"the endpoints of {args.zenoh_config}"
    say(f"slamkit serve: listening on {where}, runs into {args.output}/ROBOT "
        f"(Ctrl-C to stop){'; robots need a user and password' if args.users else ''}")
    deadline = None if args.duration is None else time.monotonic() + args.duration
    blas = single_threaded_blas()  # as a batch run has it, for the whole server (its runs share the process)
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        say("slamkit serve: stopping: finishing every robot's run")
    finally:
        with finishing():  # a second Ctrl-C waits for the runs' outputs
            server.close()
            z.close()
            blas.restore_original_limits()
    return EXIT_OK
