"""Side-by-side comparisons: every variant on every recording, in parallel processes, with a report.

Rows are appended to ``results.jsonl`` as runs finish, so an interrupted comparison keeps them and a rerun
with the same output folder skips them (resume). ``results.csv``, ``results.json`` and ``report.html``
(self-contained: tables and PNG plots inlined) are rebuilt from all rows at the end.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import itertools
import json
import resource
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import ConfigError, SlamkitError
from .run import STAGES as RUN_STAGES

__all__ = ["Variant", "compare", "parse_vary", "write_report"]

STAGES = (*(s for s in RUN_STAGES if s not in ("decode_wait", "relocalization")), "total")


@dataclass(frozen=True)
class Variant:
    name: str
    overrides: tuple[str, ...]


def parse_vary(specs: Iterable[str]) -> list[Variant]:
    """``KEY=V1,V2`` options -> the cartesian product of their values, one :class:`Variant` each."""
    axes = []
    for spec in specs:
        key, sep, values = spec.partition("=")
        if not sep or not key or not values:
            raise ConfigError(f"--vary {spec!r}: expected KEY=V1,V2,... for example registration.type=irls,gicp")
        axes.append([f"{key}={v}" for v in values.split(",")])
    if not axes:
        return [Variant("default", ())]
    return [Variant(" ".join(c), tuple(c)) for c in itertools.product(*axes)]


def load_study(path: Path) -> list[Variant]:
    """A study file: ``variants: {name: [KEY=VALUE, ...], ...}``."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"study file {path}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("variants"), dict):
        raise ConfigError(f"study file {path}: expected a mapping 'variants: {{name: [KEY=VALUE, ...]}}'")
    return [Variant(str(k), tuple(str(o) for o in (v or []))) for k, v in data["variants"].items()]


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in text)[:80]


def _run_one(recording: str, config: str | None, variant: Variant, repeat: int, out_dir: str) -> dict[str, Any]:
    """Worker: one pipeline run in this (fresh) process; returns its results row."""
    from .config import load_config
    from .registry import PluginCatalog
    from .run import detect_source, run_pipeline

    row: dict[str, Any] = {"recording": Path(recording).name, "variant": variant.name, "repeat": repeat,
                           "run_dir": out_dir, "status": "ok", "error": None}
    t0 = time.perf_counter()
    try:
        catalog = PluginCatalog()
        rec = Path(recording)
        overrides = [f"source.type={detect_source(catalog, rec)}", f"source.path={json.dumps(str(rec))}",
                     *variant.overrides, "pipeline.progress=false"]
        cfg = load_config(Path(config) if config else None, overrides, catalog)
        summary = run_pipeline(cfg, Path(out_dir), progress=False)
        row.update(frames=summary.frames, lost=summary.lost, fps=round(summary.fps, 2))
        ev = summary.evaluation or {}
        if "ate" in ev:
            row["ate_cm"] = round(ev["ate"]["rmse_m"] * 100, 3)
            row["ate_odometry_cm"] = round(ev["ate_odometry"]["rmse_m"] * 100, 3)
            rpe = ev.get("rpe", {})
            for key, col in (("per_frame_translation_m", "rpe_frame_cm"), ("per_second_translation_m", "rpe_second_cm")):
                if key in rpe and "rmse" in rpe[key]:
                    row[col] = round(rpe[key]["rmse"] * 100, 3)
            for key, col in (("per_frame_rotation_deg", "rpe_frame_deg"), ("per_second_rotation_deg", "rpe_second_deg")):
                if key in rpe and "rmse" in rpe[key]:
                    row[col] = round(rpe[key]["rmse"], 3)
        for stage in STAGES:
            if stage in summary.stage_ms:
                row[f"{stage}_median_ms"] = round(summary.stage_ms[stage]["median"], 2)
                row[f"{stage}_p95_ms"] = round(summary.stage_ms[stage]["p95"], 2)
        if summary.error:
            row.update(status="failed", error=summary.error)
    except SlamkitError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a crash in one run is a row, and the comparison goes on
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    row["total_s"] = round(time.perf_counter() - t0, 2)
    row["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    return row


def _validate(recordings: list[str], variants: list[Variant], config: str | None) -> None:
    """Every variant must resolve before anything runs: a wrong key fails now, listing the valid keys."""
    from .config import load_config
    from .registry import PluginCatalog
    from .run import detect_source

    catalog = PluginCatalog()
    for rec in recordings:
        kind = detect_source(catalog, Path(rec))
        for var in variants:
            try:
                load_config(Path(config) if config else None,
                            [f"source.type={kind}", f"source.path={json.dumps(rec)}", *var.overrides], catalog)
            except ConfigError as exc:
                raise ConfigError(f"variant {var.name!r}: {exc}") from None


def _key(row: dict[str, Any]) -> tuple[str, str, int]:
    return row["recording"], row["variant"], int(row["repeat"])


def compare(
    recordings: list[str], variants: list[Variant], output: Path, config: str | None = None, repeat: int = 1,
    jobs: int = 1, echo: Any = print,
) -> list[dict[str, Any]]:
    output.mkdir(parents=True, exist_ok=True)
    for r in recordings:
        if not Path(r).exists():
            raise ConfigError(f"recording {r} does not exist")
    _validate(recordings, variants, config)
    log = output / "results.jsonl"
    rows: list[dict[str, Any]] = []
    if log.exists():
        rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    done = {_key(r) for r in rows}
    tasks = []
    for rec, var, k in itertools.product(recordings, variants, range(repeat)):
        key = (Path(rec).name, var.name, k)
        if key in done:
            continue
        run_dir = output / "runs" / _slug(f"{key[0]}__{var.name}__r{k}")
        tasks.append((rec, config, var, k, str(run_dir)))
    if len(tasks) < len(recordings) * len(variants) * repeat:
        echo(f"resuming: {len(done)} rows already in {log}, {len(tasks)} to run")
    try:
        # a fresh process per run keeps each row's peak RSS its own (Python >= 3.11; 3.10 reuses workers)
        fresh: dict[str, Any] = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}
        with open(log, "a") as fh, ProcessPoolExecutor(max_workers=jobs, **fresh) as pool:
            futures = [pool.submit(_run_one, *t) for t in tasks]
            for fut in as_completed(futures):
                row = fut.result()
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                rows.append(row)
                ate = f"ATE {row['ate_cm']:.2f} cm" if "ate_cm" in row else row.get("error") or ""
                echo(f"[{len(rows)}] {row['recording']} | {row['variant']} | r{row['repeat']}: {row['status']} {ate}")
    finally:
        if rows:
            write_tables(rows, output)
            write_report(rows, output)
    return rows


def write_tables(rows: list[dict[str, Any]], output: Path) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    with open(output / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    (output / "results.json").write_text(json.dumps(rows, indent=1))


# -- report ----------------------------------------------------------------------------------------------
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


def write_report(rows: list[dict[str, Any]], output: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .evaluation import associate
    from .geometry import umeyama
    from .trajectory import read_tum

    summary = _summary(rows)
    cols = ["recording", "variant", "runs", "failed", *LOWER_BETTER, *HIGHER_BETTER]
    best: dict[tuple[str, str], Any] = {}
    for rec in {s["recording"] for s in summary}:
        for col in (*LOWER_BETTER, *HIGHER_BETTER):
            vals = [s[col] for s in summary if s["recording"] == rec and s[col] is not None]
            if vals:
                best[(rec, col)] = min(vals) if col in LOWER_BETTER else max(vals)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>slamkit comparison</title><style>",
             "body{font-family:sans-serif;margin:20px} table{border-collapse:collapse;font-size:13px}",
             "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right} td.l{text-align:left}",
             ".best{background:#c8f7c5;font-weight:bold} .err{color:#b00} img{max-width:100%}",
             "pre{background:#f4f4f4;padding:6px;font-size:12px}</style></head><body>",
             "<h1>slamkit comparison</h1><p>Median over repeats; best per recording and column in green.</p>",
             "<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr>"]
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
    plots = output / "plots"
    plots.mkdir(exist_ok=True)
    for rec in sorted({r["recording"] for r in rows}):
        rec_rows = [r for r in rows if r["recording"] == rec and r["status"] == "ok" and r["repeat"] == 0]
        if not rec_rows:
            continue
        fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
        gt_drawn = False
        for r in rec_rows:
            run = Path(r["run_dir"])
            try:
                t, T = read_tum(run / "trajectory.txt")
            except SlamkitError:
                continue
            cfg = yaml.safe_load((run / "config.yaml").read_text())
            src = Path(cfg["source"].get("path") or "")
            gt_file = src / "groundtruth.txt"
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
        fig.savefig(plots / f"{_slug(rec)}_trajectories.png", dpi=90, bbox_inches="tight")
        parts.append(f"<h2>{html.escape(rec)}</h2><img src='data:image/png;base64,{_png(fig)}'>")
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(12, 0.5 + 0.4 * len(rec_rows)))
        left = np.zeros(len(rec_rows))
        for stage in STAGES[:-1]:
            vals = np.array([r.get(f"{stage}_median_ms") or 0.0 for r in rec_rows])
            ax.barh([r["variant"] for r in rec_rows], vals, left=left, label=stage)
            left += vals
        ax.set(xlabel="median ms per frame, by stage", title=f"{rec}: runtime per stage")
        ax.legend(fontsize=7, ncol=4)
        fig.savefig(plots / f"{_slug(rec)}_runtime.png", dpi=90, bbox_inches="tight")
        parts.append(f"<img src='data:image/png;base64,{_png(fig)}'>")
        plt.close(fig)
    parts.append("<h2>Resolved configuration of each variant</h2>")
    seen = set()
    for r in rows:
        if r["variant"] in seen or r["status"] != "ok":
            continue
        seen.add(r["variant"])
        cfg_path = Path(r["run_dir"]) / "config.yaml"
        if cfg_path.exists():
            parts.append(f"<h3>{html.escape(r['variant'])}</h3><pre>{html.escape(cfg_path.read_text())}</pre>")
    parts.append("</body></html>")
    path = output / "report.html"
    path.write_text("\n".join(parts))
    return path
