"""``slamkit map``: what a saved map file holds, and its export as files other tools read (``slamkit run --map``
makes one)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..contract.stages import SurfaceFusion
from ..tools.maps import Map, merge_maps, saved_surface
from ._common import EXIT_OK, add_config_options, open_session


def register(sub: Any) -> None:
    m = sub.add_parser("map", help="a saved map file: info, export, merge")
    ms = m.add_subparsers(dest="action", required=True)
    i = ms.add_parser("info", help="sessions, keyframes, edges, extent and size of a map file")
    i.add_argument("file")
    i.set_defaults(func=info)
    e = ms.add_parser("export", help="per-session trajectories, the whole map.ply and the floor plan of all sessions")
    e.add_argument("file")
    e.add_argument("--output", "-o", required=True, help="the folder to write into")
    add_config_options(e, "pipeline YAML whose surface stage fuses mesh.ply (default: the surface of the config "
                          "that made the map; --set surface.type=tsdf to add one)")
    e.set_defaults(func=export)
    g = ms.add_parser("merge", help="map B placed into map A's frame where place recognition links them, as a new file")
    g.add_argument("a", help="the map whose frame the merged map keeps")
    g.add_argument("b", help="the map placed into it")
    g.add_argument("--output", "-o", required=True, help="the merged map file (must not exist)")
    add_config_options(g, "pipeline YAML for the place recognition and the verification (default: the defaults)")
    g.set_defaults(func=merge)


def info(args: argparse.Namespace) -> int:
    with Map.open(args.file) as m:
        for line in m.info().lines():
            print(line)
    return EXIT_OK


def export(args: argparse.Namespace) -> int:
    with Map.open(args.file) as m:
        saved = [f"surface.{k}={json.dumps(v)}" for k, v in saved_surface(m.file).items()]  # (JSON is YAML)
        args.set = [*saved, *(args.set or [])]  # the user's settings last: they win
        surface = open_session(None, args).config.build("surface", SurfaceFusion)
        for line in m.export(Path(args.output), surface).lines():
            print(line)
    return EXIT_OK


def merge(args: argparse.Namespace) -> int:
    config = open_session(None, args).config
    result = merge_maps(Path(args.a), Path(args.b), Path(args.output), config)
    for line in result.lines():
        print(line)
    return EXIT_OK
