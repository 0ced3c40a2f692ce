"""``slamkit plugins``: the installed plugins by kind, where each comes from, and its config fields with the values
a run uses (the packaged defaults' where a pipeline names the plugin) and their descriptions."""

from __future__ import annotations

import argparse
import json
import shutil
import textwrap
from typing import Any

from ..contract.config import effective_config
from ..contract.kinds import STAGE_KINDS, kind_named
from ..contract.registry import PluginCatalog


def register(sub: Any) -> None:
    pl = sub.add_parser("plugins", help="list the installed plugins and their config fields")
    pl.add_argument("--kind", help=f"only this kind ({', '.join(k.name for k in STAGE_KINDS)})")
    pl.add_argument("--json", action="store_true", help="machine-readable output")
    pl.set_defaults(func=main)


def _field_lines(name: str, f: dict[str, Any], width: int) -> list[str]:
    value = f.get("value", f["default"])
    shown = "required" if f["required"] and value is None else f"= {value!r}"
    if "value" in f and f["value"] != f["default"] and not f["required"]:
        shown += f"  (class default {f['default']!r})"
    lines = [f"      {name}: {f['type']} {shown}"]
    if f["description"]:
        lines += textwrap.wrap(f["description"], width=width, initial_indent=" " * 10, subsequent_indent=" " * 10)
    return lines


def main(args: argparse.Namespace) -> int:
    catalog = PluginCatalog()
    infos = catalog.all()
    if args.kind:
        only = kind_named(args.kind).name
        infos = [i for i in infos if i.kind == only]
    described = [i.describe(effective_config(catalog, i.kind, i.name)) for i in infos]
    if args.json:
        print(json.dumps(described, indent=2))
        return 0
    width = max(60, min(110, shutil.get_terminal_size((100, 24)).columns))
    print("Values are what a run uses when its pipeline names the plugin (the packaged defaults' shared settings "
          "kept); the class default follows where it differs.")
    for kind in STAGE_KINDS:
        group = [d for d in described if d["kind"] == kind.name]
        if not group:
            continue
        print(f"{kind.name}: {kind.summary}")
        for d in group:
            print(f"  {d['name']:<24} {d['description']}  [{d['origin']}]")
            for fname, f in d["config"].items():
                print("\n".join(_field_lines(fname, f, width)))
    return 0
