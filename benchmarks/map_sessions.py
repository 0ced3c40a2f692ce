"""Maps that last: a map made from one recording, then a second recording of the same place localized in it
(``--map FILE --localize``) and, separately, added to it as a second session (``--map FILE``).

Per pair: the share of the second recording's frames localized in the saved map, its ATE in the saved map's frame
(the first session's alignment to the ground truth applied, the second session not aligned again) beside its ATE
tracked on its own (aligned on its own), the map file's size per keyframe, the time to open and load the map, the
time the first frame took to be placed in it (relocalization, where it was relocalized at once), and the
processing milliseconds per frame (after decoding, median) localized against tracked alone.

    python benchmarks/map_sessions.py --write docs/benchmarks/maps.md
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from _tables import Tables

import slamkit
from slamkit.testing import make_tum_folder

ROOT = Path(__file__).resolve().parents[1]


def _cm(ev: dict[str, Any] | None, key: str) -> str:
    v = (ev or {}).get(key) or {}
    return f"{v['rmse_m'] * 100:.2f}" if "rmse_m" in v else "-"


def _first_frame(stats: dict[str, Any]) -> str:
    r = stats["per_frame"][0]
    how = "relocalized" if "relocalized_to" in r else "own segment, joined later" if stats["map"]["localized"] else "own segment"
    return f"{how}, {r['timings_ms'].get('relocalization', 0.0):.0f} ms"


def pair(echo: Tables, name: str, first: Path, second: Path, tmp: Path) -> None:
    map_path = tmp / f"{name}.map"
    made = slamkit.run(first, output=tmp / f"{name}-map", map=map_path)
    alone = slamkit.run(second, output=tmp / f"{name}-alone")
    size_kb = map_path.stat().st_size / made.stats["map"]["new_keyframes"] / 1024
    for mode in ("localize", "extend"):
        path = map_path if mode == "localize" else shutil.copy(map_path, tmp / f"{name}-extend.map")
        r = slamkit.run(second, output=tmp / f"{name}-{mode}", map=path, localize=mode == "localize")
        m, ev = r.stats["map"], r.stats.get("evaluation")
        ms = r.stats["stage_ms"]["total"]["median"]
        echo(f"| {name} | {mode} | {m['localized']} / {r.frames} ({m['localized'] / r.frames:.1%}) | "
             f"{_cm(ev, 'ate_in_saved_frame')} | {_cm(ev, 'ate')} | {_cm(alone.stats.get('evaluation'), 'ate')} | "
             f"{size_kb:.0f} | {m['open_s'] + m['load_s']:.2f} | {_first_frame(r.stats)} | {ms:.1f} | "
             f"{alone.stats['stage_ms']['total']['median']:.1f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    echo = Tables("Maps across sessions", __doc__.split("\n\n")[1].replace("\n", " "), args.write)
    echo("| map, then | second session | frames localized | ATE in the saved frame cm | ATE, own alignment cm "
         "| tracked alone cm | map kB per keyframe | open s | first frame | ms/frame | ms/frame alone |")
    echo("|---|---|---|---|---|---|---|---|---|---|---|")
    data = ROOT.parent / "shared" / "data"
    xyz, rpy = data / "tum_fr1_xyz_head150", data / "tum_fr1_rpy_head150"
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        if xyz.exists() and rpy.exists():
            pair(echo, "fr1_xyz, then fr1_rpy", xyz, rpy, tmp)
            pair(echo, "fr1_rpy, then fr1_xyz", rpy, xyz, tmp)
        loop = make_tum_folder(tmp / "loop", ["source.path=loop", "source.n_frames=90"])
        sweep = make_tum_folder(tmp / "sweep", ["source.path=sweep", "source.n_frames=40"])
        pair(echo, "synthetic loop, then a sweep", loop, sweep, tmp)
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
