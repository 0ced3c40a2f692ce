"""The thesis's ICP study (configs/studies/thesis.yaml): its four ICP variants and the modern ones on one SIFT +
RANSAC seed, on the TUM excerpts from four start frames; the ranking with its spread, the paired tests, the
thesis's finding beside the measured one, and a screenshot of the report.

    python benchmarks/thesis_study.py --write docs/benchmarks/thesis_study.md --screenshot docs/assets/compare_report.png

The comparison's folder (``--out``) keeps every run: a second call with the same folder only rebuilds the tables.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from _tables import Tables

from slamkit.tools.compare import load_study
from slamkit.tools.statistics import friedman, pairwise, reference_lines, summarize

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "configs" / "studies" / "thesis.yaml"


def screenshot(report: Path, png: Path, echo: Tables) -> None:
    """The top of the report in a 1280-pixel-wide headless Chromium window."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        echo("(no screenshot: install chromium)")
        return
    png.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    "--window-size=1280,1900", f"--screenshot={png.resolve()}", report.resolve().as_uri()],
                   check=True, capture_output=True, timeout=120)
    print(f"wrote {png}")


def tables(rows: list[dict], echo: Tables) -> None:
    study = load_study(STUDY)
    order = [v.name for v in study.variants]
    ranked = summarize(rows, order)
    tests = pairwise(rows, order)
    echo("| rank | variant | samples | failed | ATE mean cm | sd | median | min | max | ms/frame p50 | p95 | peak MB |")
    echo("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for s in ranked:
        a, ms = s.ate, s.proc_ms
        cells = [s.rank, s.variant, s.samples, s.failed, *(f"{a[k]:.2f}" if a else "-" for k in
                                                          ("mean", "std", "median", "min", "max")),
                 *(f"{ms[k]:.1f}" if ms else "-" for k in ("p50", "p95")), f"{s.peak_rss_mb:.0f}" if s.peak_rss_mb else "-"]
        echo("| " + " | ".join(map(str, cells)) + " |")
    echo()
    top = ranked[0].variant
    echo(f"Paired tests of the first-ranked variant, {top}, against each other (Wilcoxon signed-rank over the samples "
         "both tracked, p adjusted with Holm's method over every pair):")
    echo()
    echo("| a | b | n | mean ATE a - b (cm) | p | p (Holm) | verdict |")
    echo("|---|---|---|---|---|---|---|")
    for t in tests:
        if top in (t.a, t.b):
            p = "" if t.p is None else f"{t.p:.3g}"
            holm = "" if t.p_holm is None else f"{t.p_holm:.3g}"
            echo(f"| {t.a} | {t.b} | {t.n} | {t.mean_diff_cm:+.3f} | {p} | {holm} | {t.verdict} |")
    echo()
    omnibus = friedman(rows, order)
    if omnibus is not None:
        echo(f"Friedman's test over the {omnibus[0]} samples every variant tracked (do the {len(order)} variants "
             f"differ at all?): statistic {omnibus[1]:.2f}, p = {omnibus[2]:.3g}.")
        echo()
    echo("Against the thesis:")
    echo()
    for line in reference_lines(study.reference or {}, ranked, tests):
        echo(f"- {line}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", action="append", type=Path, help="recording(s) (default: the TUM excerpts)")
    ap.add_argument("--starts", type=int, nargs="+", default=[0, 20, 40, 60])
    ap.add_argument("--jobs", "-j", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "thesis_study", help="the comparison's folder")
    ap.add_argument("--write", type=Path, help="also write the tables as a dated Markdown page")
    ap.add_argument("--screenshot", type=Path, help="a PNG of the report's top (headless Chromium)")
    args = ap.parse_args()
    data = ROOT.parent / "shared" / "data"
    recordings = args.recording or [data / "tum_fr1_xyz_head150", data / "tum_fr1_rpy_head150"]
    cmd = [sys.executable, "-m", "slamkit.cli", "compare", *map(str, recordings), "--study", str(STUDY), "--starts",
           *map(str, args.starts), "-j", str(args.jobs), "-q", "-o", str(args.out)]
    subprocess.run(cmd, check=True)
    echo = Tables("The thesis's ICP study", f"`{' '.join(['slamkit', *cmd[3:]])}` (the study file: "
                  "configs/studies/thesis.yaml); each sample is a recording from a start frame. Milliseconds are "
                  "processing time per frame, decoding excluded, with two runs at a time on the machine below.",
                  args.write)
    tables(json.loads((args.out / "results.json").read_text()), echo)
    if args.screenshot:
        screenshot(args.out / "report.html", args.screenshot, echo)
        echo()
        echo(f"![The report of this study](../assets/{args.screenshot.name})")
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
