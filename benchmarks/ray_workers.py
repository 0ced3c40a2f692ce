"""Comparisons on Ray: one comparison run by the local executor and by a Ray started on this machine, with one and
with two workers (CPUs); wall time, seconds per run, and whether every ATE equals the local executor's.

    python benchmarks/ray_workers.py --write docs/benchmarks/ray.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _tables import Tables

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", action="append", type=Path, help="recording(s) (default: the TUM excerpts)")
    ap.add_argument("--vary", default="registration.type=gicp,point_to_plane,irls,kiss_icp")
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    data = ROOT.parent / "shared" / "data"
    recordings = [str(r) for r in args.recording or [data / "tum_fr1_xyz_head150", data / "tum_fr1_rpy_head150"]]
    base = ["compare", *recordings, "--vary", args.vary, "-q"]
    echo = Tables("Comparisons on Ray", f"`slamkit {' '.join(base)} -j N [--executor ray]`, each setting into a "
                  "fresh folder. Ray's wall time includes starting Ray on this machine (a few seconds); on a cluster "
                  "each worker node adds its CPUs.", args.write)
    echo("| executor | workers | runs | wall s | s per run | every ATE equal to local, 1 worker |")
    echo("|---|---|---|---|---|---|")
    reference: dict[tuple[str, str], float] | None = None
    with tempfile.TemporaryDirectory() as tmp:
        for executor, jobs in (("local", 1), ("local", 2), ("ray", 1), ("ray", 2)):
            out = Path(tmp) / f"{executor}{jobs}"
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "slamkit.cli", *base, "-j", str(jobs), "--executor", executor, "-o", str(out)]
            subprocess.run(cmd, check=True, capture_output=True)
            wall = time.perf_counter() - t0
            rows = json.loads((out / "results.json").read_text())
            ates = {(r["recording"], r["variant"]): r.get("ate_cm") for r in rows}
            reference = reference or ates
            echo(f"| {executor} | {jobs} | {len(rows)} | {wall:.1f} | {wall / len(rows):.1f} | "
                 f"{'yes' if ates == reference else 'no'} |")
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
