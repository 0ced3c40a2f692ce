"""The report of a comparison: a self-contained ``report.html`` (tables, PNG plots inlined) and ``plots/``."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.errors import SlamkitError
from ..core.evaluation import associate
from ..core.geometry import umeyama
from ..io.trajectory import read_tum
from ..session.result import STAGES as RUN_STAGES

__all__ = ["STAGES", "slug", "write_report"]

#: the stages a comparison tabulates (the reader thread's waits and relocalization are not per-frame work)
STAGES = (*(s for s in RUN_STAGES if s not in ("decode_wait", "relocalization")), "total")

LOWER_BETTER = ("ate_cm", "ate_odometry_cm", "rpe_frame_cm", "rpe_frame_deg", "rpe_second_cm", "rpe_second_deg",
                "lost", "total_median_ms", "total_p95_ms", "peak_rss_mb")
HIGHER_BETTER = ("fps",)


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode()


def _summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Median over repeats per (recording, variant)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["recording"], r["variant"]), []).append(r)
    out = []
    for (rec, var), rs in sorted(groups.items()):
        ok = [r for r in rs if r["status"] == "ok"]
        row: dict[str, Any] = {"recording": rec, "variant": var, "runs": len(rs), "failed": len(rs) - len(ok)}
        for col in (*LOWER_BETTER, *HIGHER_BETTER):
            vals = [r[col] for r in ok if r.get(col) is not None]
            row[col] = round(float(np.median(vals)), 3) if vals else None
        row["error"] = next((r["error"] for r in rs if r.get("error")), None)
        out.append(row)
    return out


def slug(text: str) -> str:
    """A file-name-safe form of a recording or variant name."""
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in text)[:80]


def write_report(rows: list[dict[str, Any]], output: Path) -> Path:
    """``report.html`` from every row so far: the summary table, per recording the trajectories against ground
    truth and the runtime per stage (also in ``plots/``), and each variant's resolved configuration."""
    import matplotlib

    matplotlib.use("Agg")
    parts = [_HEAD, *_table(_summary(rows))]
    plots = output / "plots"
    plots.mkdir(exist_ok=True)
    for rec in sorted({r["recording"] for r in rows}):
        rec_rows = [r for r in rows if r["recording"] == rec and r["status"] == "ok" and r["repeat"] == 0]
        if rec_rows:
            parts.append(f"<h2>{html.escape(rec)}</h2><img src='data:image/png;base64,{_trajectories(rec, rec_rows, plots)}'>")
            parts.append(f"<img src='data:image/png;base64,{_runtime(rec, rec_rows, plots)}'>")
    parts += _configs(rows)
    parts.append("</body></html>")
    path = output / "report.html"
    path.write_text("\n".join(parts))
    return path


_HEAD = "\n".join([
    "<!doctype html><html><head><meta charset='utf-8'><title>slamkit comparison</title><style>",
    "body{font-family:sans-serif;margin:20px} table{border-collapse:collapse;font-size:13px}",
    "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right} td.l{text-align:left}",
    ".best{background:#c8f7c5;font-weight:bold} .err{color:#b00} img{max-width:100%}",
    "pre{background:#f4f4f4;padding:6px;font-size:12px}</style></head><body>",
    "<h1>slamkit comparison</h1><p>Median over repeats; best per recording and column in green.</p>",
])


def _table(summary: list[dict[str, Any]]) -> list[str]:
    cols = ["recording", "variant", "runs", "failed", *LOWER_BETTER, *HIGHER_BETTER]
    best: dict[tuple[str, str], Any] = {}
    for rec in {s["recording"] for s in summary}:
        for col in (*LOWER_BETTER, *HIGHER_BETTER):
            vals = [s[col] for s in summary if s["recording"] == rec and s[col] is not None]
            if vals:
                best[(rec, col)] = min(vals) if col in LOWER_BETTER else max(vals)
    parts = ["<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr>"]
    for s in summary:
        cells = []
        for c in cols:
            v = s.get(c)
            cls = "l" if c in ("recording", "variant") else ""
            if v is not None and best.get((s["recording"], c)) == v and s["runs"] > s["failed"]:
                cls += " best"
            cells.append(f"<td class='{cls}'>{'' if v is None else html.escape(str(v))}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
        if s["error"]:
            parts.append(f"<tr><td class='l err' colspan='{len(cols)}'>{html.escape(s['error'])}</td></tr>")
    parts.append("</table>")
    return parts


def _trajectories(rec: str, rec_rows: list[dict[str, Any]], plots: Path) -> str:
    """Top and side views of every variant's trajectory aligned to the ground truth, and its error over time."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    gt_drawn = False
    for r in rec_rows:
        run = Path(r["run_dir"])
        try:
            t, T = read_tum(run / "trajectory.txt")
        except SlamkitError:
            continue
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        gt_file = Path(cfg["source"].get("path") or "") / "groundtruth.txt"
        if not gt_file.exists():
            axes[0].plot(T[:, 0, 3], T[:, 1, 3], label=r["variant"])
            continue
        tg, Tg = read_tum(gt_file)
        i, j = associate(t, tg, 0.02)
        if len(i) < 3:
            continue
        S = umeyama(T[i, :3, 3], Tg[j, :3, 3])
        p = T[i, :3, 3] @ S[:3, :3].T + S[:3, 3]
        g = Tg[j, :3, 3]
        if not gt_drawn:
            axes[0].plot(g[:, 0], g[:, 1], "k--", lw=2, label="ground truth")
            axes[1].plot(g[:, 0], g[:, 2], "k--", lw=2, label="ground truth")
            gt_drawn = True
        axes[0].plot(p[:, 0], p[:, 1], label=r["variant"])
        axes[1].plot(p[:, 0], p[:, 2], label=r["variant"])
        axes[2].plot(t[i] - t[i][0], np.linalg.norm(p - g, axis=1) * 100, label=r["variant"])
    axes[0].set(title=f"{rec}: top view (x-y, m)", aspect="equal", adjustable="datalim")
    axes[1].set(title="side view (x-z, m)", aspect="equal", adjustable="datalim")
    axes[2].set(title="translation error over time", xlabel="s", ylabel="cm")
    axes[0].legend(fontsize=7)
    fig.savefig(plots / f"{slug(rec)}_trajectories.png", dpi=90, bbox_inches="tight")
    png = _png(fig)
    plt.close(fig)
    return png


def _runtime(rec: str, rec_rows: list[dict[str, Any]], plots: Path) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 0.5 + 0.4 * len(rec_rows)))
    left = np.zeros(len(rec_rows))
    for stage in STAGES[:-1]:
        vals = np.array([r.get(f"{stage}_median_ms") or 0.0 for r in rec_rows])
        ax.barh([r["variant"] for r in rec_rows], vals, left=left, label=stage)
        left += vals
    ax.set(xlabel="median ms per frame, by stage", title=f"{rec}: runtime per stage")
    ax.legend(fontsize=7, ncol=4)
    fig.savefig(plots / f"{slug(rec)}_runtime.png", dpi=90, bbox_inches="tight")
    png = _png(fig)
    plt.close(fig)
    return png


def _configs(rows: list[dict[str, Any]]) -> list[str]:
    parts = ["<h2>Resolved configuration of each variant</h2>"]
    seen = set()
    for r in rows:
        if r["variant"] in seen or r["status"] != "ok":
            continue
        seen.add(r["variant"])
        cfg_path = Path(r["run_dir"]) / "config.yaml"
        if cfg_path.exists():
            parts.append(f"<h3>{html.escape(r['variant'])}</h3><pre>{html.escape(cfg_path.read_text())}</pre>")
    return parts
