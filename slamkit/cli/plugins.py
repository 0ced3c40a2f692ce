"""``slamkit plugins``: the installed plugins by kind, where each comes from and its config fields."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ..contract.kinds import STAGE_KINDS, kind_named
from ..contract.registry import PluginCatalog


def register(sub: Any) -> None:
    pl = sub.add_parser("plugins", help="list the installed plugins and their config fields")
    pl.add_argument("--kind", help=f"only this kind ({', '.join(k.name for k in STAGE_KINDS)})")
    pl.add_argument("--json", action="store_true", help="machine-readable output")
    pl.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    catalog = PluginCatalog()
    infos = catalog.all()
    if args.kind:
        only = kind_named(args.kind).name
        infos = [i for i in infos if i.kind == only]
    if args.json:
        print(json.dumps([i.describe() for i in infos], indent=2))
        return 0
    for kind in STAGE_KINDS:
        group = [i for i in infos if i.kind == kind.name]
        if not group:
            continue
        print(f"{kind.name}: {kind.summary}")
        for info in group:
            d = info.describe()
            print(f"  {info.name:<24} {d['description']}  [{info.origin}]")
            for fname, f in d["config"].items():
                default = "required" if f["required"] else f"= {f['default']!r}"
                print(f"      {fname}: {f['type']} {default}")
    return 0
