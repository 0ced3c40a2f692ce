"""The report of a comparison: a self-contained ``report.html`` (tables, PNG plots inlined; it fits a 1280-pixel
window) and the plots in ``plots/``."""

from __future__ import annotations

import base64
import datetime
import html
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._version import __version__
from ..core.errors import SlamkitError
from ..core.evaluation import associate
from ..core.geometry import umeyama
from ..io.trajectory import read_tum
from ..session.result import STAGES as RUN_STAGES

if TYPE_CHECKING:
    from .compare import Plan
    from .statistics import ConfigDiff, PairTest, VariantSummary

__all__ = ["STAGES", "in_span", "slug", "write_report"]

F64 = NDArray[np.float64]

#: the stages a comparison tabulates (the reader thread's waits and relocalization are not per-frame work)
STAGES = (*(s for s in RUN_STAGES if s not in ("decode_wait", "relocalization")), "total")

#: width of every plot, in inches at DPI: 1170 pixels, inside a 1280-pixel window with the page's margins
WIDTH_IN, DPI = 13.0, 90

RUNTIME_NOTE = ("Runtime is processing milliseconds per frame on the frame path (tracking and the hand-off to the "
                "mapper), pooled over every frame of every run of a variant; decoding is excluded (it runs in a "
                "reader thread beside the tracker), and so is the mapper thread's keyframe work.")


def slug(text: str) -> str:
    """A file-name-safe form of a recording or variant name."""
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in text)[:80]


def _png(fig: Any, path: Path) -> str:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return f"<img src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>"


def _f(value: float | None, digits: int = 2) -> str:
    return "" if value is None else f"{value:.{digits}f}"


def _esc(value: Any) -> str:
    return html.escape(str(value))


def summary_lines(rows: list[dict[str, Any]], plan: Plan) -> list[str]:
    """The ranking (and the reference's finding beside the measured one) in a few lines, for the terminal."""
    from .statistics import pairwise, reference_lines, summarize

    order = [v.name for v in plan.variants if any(r["variant"] == v.name for r in rows)]
    ranked = summarize(rows, order)
    out = [f"{s.rank}. {s.variant}: ATE " + (f"{s.ate['mean']:.2f} cm mean, {s.ate['min']:.2f} to {s.ate['max']:.2f} "
                                             f"over {s.samples} sample(s)" if s.ate else "none")
           + (f", {s.proc_ms['p50']:.1f} ms/frame p50" if s.proc_ms else "") + (f", {s.failed} failed" if s.failed else "")
           for s in ranked]
    if plan.reference:
        out += reference_lines(plan.reference, ranked, pairwise(rows, order, plan.alpha))
    return out


def write_report(rows: list[dict[str, Any]], plan: Plan, executor: str) -> Path:
    """``report.html`` from every row so far: what was compared, the ranking, what each variant changes, the paired
    tests, the reference's finding beside the measured one, the plots, ATE per sample and each variant's config."""
    import matplotlib

    matplotlib.use("Agg")
    from .statistics import config_diffs, friedman, pairwise, reference_lines, sample_ates, summarize

    order = [v.name for v in plan.variants if any(r["variant"] == v.name for r in rows)]
    ranked = summarize(rows, order)
    tests = pairwise(rows, order, plan.alpha)
    plots = plan.output / "plots"
    plots.mkdir(exist_ok=True)
    parts = [_HEAD, *_intro(rows, plan, executor), *_ranking(ranked), *_diffs(config_diffs(rows, order), order)]
    parts += _tests(tests, ranked, plan.alpha, friedman(rows, order), overlapping=len(plan.starts) > 1)
    if plan.reference:
        parts += ["<h2>Against the reference</h2>", *(f"<p>{_esc(line)}</p>" for line in
                                                       reference_lines(plan.reference, ranked, tests))]
    samples = sample_ates(rows)
    parts += ["<h2>Accuracy and runtime</h2>", _ate_plot(ranked, samples, plots / "ate.png"),
              _runtime_plot(ranked, plots / "runtime_vs_accuracy.png"), _stage_plot(ranked, plots / "stages.png")]
    for rec in sorted({r["recording"] for r in rows}):
        first = [r for r in rows if r["recording"] == rec and r["status"] == "ok" and r["repeat"] == 0
                 and r.get("start", 0) == min(plan.starts)]
        if first:
            parts += [f"<h3>{_esc(rec)} from frame {min(plan.starts)}</h3>",
                      _trajectories(rec, first, plots / f"{slug(rec)}_trajectories.png")]
    parts += [*_per_sample(samples, order), *_configs(rows, order), "</body></html>"]
    path = plan.output / "report.html"
    path.write_text("\n".join(parts))
    return path


_HEAD = "\n".join([
    "<!doctype html><html><head><meta charset='utf-8'><title>slamkit comparison</title><style>",
    "body{font-family:sans-serif;margin:16px auto;max-width:1220px;font-size:14px}",
    "table{border-collapse:collapse;font-size:13px;margin:6px 0}",
    "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right} td.l,th.l{text-align:left}",
    ".best{background:#c8f7c5;font-weight:bold} .err{color:#b00} img{max-width:100%} .note{color:#555}",
    "pre{background:#f4f4f4;padding:6px;font-size:12px;white-space:pre-wrap}</style></head><body>",
    "<h1>slamkit comparison</h1>",
])


def _intro(rows: list[dict[str, Any]], plan: Plan, executor: str) -> list[str]:
    recs = sorted({r["recording"] for r in rows})
    failed = sum(1 for r in rows if r["status"] != "ok")
    return [
        f"<p>{len(plan.variants)} variants on {len(recs)} recording(s) ({_esc(', '.join(recs))}) from start frame(s) "
        f"{_esc(', '.join(map(str, plan.starts)))}, {plan.repeat} repeat(s): {len(rows)} runs, {failed} failed. "
        f"slamkit {__version__}, {executor} executor, {datetime.date.today().isoformat()}.</p>",
        "<p class='note'>A sample is a recording from a start frame; ATE is the RMSE of the optimized trajectory after "
        "an SE(3) alignment to the ground truth, in cm. Runs are deterministic: repeats measure only the spread of "
        f"the timings. {RUNTIME_NOTE}</p>",
    ]


def _ranking(ranked: list[VariantSummary]) -> list[str]:
    head = ["rank", "variant", "samples", "failed", "ATE mean &plusmn; sd", "median", "min &ndash; max",
            "odometry ATE", "RPE/frame cm", "lost frames", "ms p50", "ms p95", "peak MB"]
    best_ate = min((s.ate["mean"] for s in ranked if s.ate), default=None)
    best_ms = min((s.proc_ms["p50"] for s in ranked if s.proc_ms), default=None)
    out = ["<h2>Ranking</h2><p class='note'>By mean ATE over the samples (variants with a failed run last); best "
           "mean ATE and fastest p50 in green.</p><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for s in ranked:
        a, ms = s.ate, s.proc_ms
        cells = [str(s.rank), s.variant, str(s.samples), str(s.failed),
                 f"{a['mean']:.2f} &plusmn; {a['std']:.2f}" if a else "", _f(a.get("median")),
                 f"{a['min']:.2f} &ndash; {a['max']:.2f}" if a else "", _f(s.ate_odometry_mean),
                 _f(s.rpe_frame_cm_mean, 3), str(s.lost), _f(ms.get("p50"), 1), _f(ms.get("p95"), 1),
                 _f(s.peak_rss_mb, 0)]
        cls = ["", "l", "", "", "best" if a and a["mean"] == best_ate else "", "", "", "", "", "",
               "best" if ms and ms["p50"] == best_ms else "", "", ""]
        out.append("<tr>" + "".join(f"<td class='{c}'>{v if '&' in v else _esc(v)}</td>" for c, v in zip(cls, cells))
                   + "</tr>")
    return [*out, "</table>"]


def _diffs(diffs: dict[str, ConfigDiff], order: list[str]) -> list[str]:
    if not order:
        return []
    out = [f"<h2>What each variant changes</h2><p class='note'>Against the first variant, {_esc(order[0])}: the keys "
           "of the resolved configuration that both have and that differ (the recording and start frame aside), and "
           "the settings only its own plugins have, at the values it ran with.</p><table>"
           "<tr><th class='l'>variant</th><th class='l'>differs in</th><th class='l'>its plugins' own settings</th></tr>"]
    for v in order[1:]:
        d = diffs.get(v)
        if d is None:
            continue
        changed = "; ".join(f"{k}: {a!r} \u2192 {b!r}" for k, a, b in d.changed) or "nothing"
        own = "; ".join(f"{k}: {b!r}" for k, b in d.own)
        out.append(f"<tr><td class='l'>{_esc(v)}</td><td class='l'>{_esc(changed)}</td>"
                   f"<td class='l note'>{_esc(own)}</td></tr>")
    return [*out, "</table>"]


#: the caveat where samples are start windows of one recording
_OVERLAP = (" <b>Caveat:</b> samples that start at different frames of one recording share most of their frames, so "
            "they are not independent, as the tests assume: read their p-values as optimistic, and count the "
            "recordings, not the start frames, as the evidence.")


def _tests(tests: list[PairTest], ranked: list[VariantSummary], alpha: float,
           friedman_result: tuple[int, float, float] | None, overlapping: bool = False) -> list[str]:
    if not tests:
        return []
    top = ranked[0].variant
    head = ("<tr><th class='l'>a</th><th class='l'>b</th><th>n</th><th>mean ATE a &minus; b (cm)</th><th>p</th>"
            "<th>p (Holm)</th><th class='l'>verdict</th></tr>")

    def row(t: PairTest) -> str:
        return (f"<tr><td class='l'>{_esc(t.a)}</td><td class='l'>{_esc(t.b)}</td><td>{t.n}</td>"
                f"<td>{t.mean_diff_cm:+.3f}</td><td>{_f(t.p, 3)}</td><td>{_f(t.p_holm, 3)}</td>"
                f"<td class='l'>{_esc(t.verdict)}</td></tr>")
    mine = [t for t in tests if top in (t.a, t.b)]
    omnibus = ""
    if friedman_result is not None:
        n, stat, p = friedman_result
        omnibus = (f" Friedman's test over the {n} samples every variant tracked: statistic {stat:.2f}, p = {p:.3g} "
                   f"({'the variants differ' if p < alpha else 'no difference shown'} at {alpha}).")
    out = [f"<h2>Is a difference real?</h2><p class='note'>Paired over the samples both variants tracked: the "
           f"Wilcoxon signed-rank test (two-sided), its p-values adjusted for all {len(tests)} pairs with Holm's "
           f"method; significant below {alpha}.{omnibus}{_OVERLAP if overlapping else ''} The first-ranked variant "
           "against each other:</p>",
           "<table>" + head + "".join(row(t) for t in mine) + "</table>"]
    if len(tests) > len(mine):
        out.append("<details><summary>every pair</summary><table>" + head + "".join(row(t) for t in tests)
                   + "</table></details>")
    return out


def _ate_plot(ranked: list[VariantSummary], samples: dict[str, dict[Any, float]], path: Path) -> str:
    import matplotlib.pyplot as plt

    names = [s.variant for s in ranked if samples.get(s.variant)][::-1]
    fig, ax = plt.subplots(figsize=(WIDTH_IN, 1.2 + 0.42 * max(1, len(names))))
    data = [list(samples[n].values()) for n in names]
    if data:
        import matplotlib

        horizontal = {"orientation": "horizontal"} if tuple(map(int, matplotlib.__version__.split(".")[:2])) >= (3, 10) \
            else {"vert": False}
        ax.boxplot(data, widths=0.5, showfliers=False, **horizontal)
        rng = np.random.default_rng(0)
        for i, vals in enumerate(data, 1):
            ax.scatter(vals, i + rng.uniform(-0.12, 0.12, len(vals)), s=14, alpha=0.7, zorder=3)
        ax.set_yticks(range(1, len(names) + 1), names)
    ax.set(xlabel="ATE RMSE (cm), one point per sample (recording, start frame)", title="ATE per variant")
    ax.grid(axis="x", alpha=0.3)
    return _png(fig, path)


def _runtime_plot(ranked: list[VariantSummary], path: Path) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(WIDTH_IN, 4.8))
    for s in ranked:
        if s.ate and s.proc_ms:
            p50, p95 = s.proc_ms["p50"], s.proc_ms["p95"]
            a = s.ate  # (the bar spans the samples: a +/- sd bar would reach below 0 cm where they spread)
            ax.errorbar(p50, a["mean"], xerr=[[0.0], [p95 - p50]], yerr=[[a["mean"] - a["min"]], [a["max"] - a["mean"]]],
                        fmt="o", capsize=3, label=s.variant)
    ax.set(xlabel="processing ms per frame: p50 (bar to p95), decoding excluded",
           ylabel="mean ATE (cm), bar: min to max over samples", title="runtime against accuracy")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # a legend, not labels beside the points: close points overlap
        ax.legend(fontsize=8, loc="best")
    return _png(fig, path)


def _stage_plot(ranked: list[VariantSummary], path: Path) -> str:
    import matplotlib.pyplot as plt

    rows = [s for s in ranked if s.stage_mean_ms][::-1]
    fig, ax = plt.subplots(figsize=(WIDTH_IN, 1.2 + 0.42 * max(1, len(rows))))
    stages = [st for st in STAGES if st not in ("decode", "total")]
    left = np.zeros(len(rows))
    for st in stages:
        vals = np.array([s.stage_mean_ms.get(st, 0.0) for s in rows])
        if vals.any():
            ax.barh([s.variant for s in rows], vals, left=left, label=st)
            left += vals
    other = np.array([max(0.0, s.proc_ms.get("mean", 0.0) - lft) for s, lft in zip(rows, left)])
    ax.barh([s.variant for s in rows], other, left=left, label="untimed", color="#ccc")
    ax.set(xlabel="mean ms per frame by stage (the bars add up to the mean processing time; decoding excluded)",
           title="where the time goes")
    ax.legend(fontsize=8, ncol=10, loc="upper center", bbox_to_anchor=(0.5, -0.25 - 0.6 / max(1, len(rows))))
    return _png(fig, path)


def _ground_truth(recording: str) -> tuple[np.ndarray, np.ndarray] | None:
    from ..session.session import Session

    try:
        gt = Session.open(recording).source().ground_truth()
    except SlamkitError:
        return None
    if not gt:
        return None
    return np.array([p.timestamp for p in gt]), np.stack([p.T_world_cam for p in gt])


def in_span(t_gt: F64, t: list[F64], margin_s: float = 0.05) -> NDArray[np.bool_]:
    """Which ground-truth stamps ``t_gt`` lie within the span the trajectories ``t`` cover (a recording's ground
    truth starts before the run's first frame and ends after its last: the plot shows what was run)."""
    if not t or not any(len(x) for x in t):
        return np.zeros(len(t_gt), bool)
    lo = min(float(x[0]) for x in t if len(x)) - margin_s
    hi = max(float(x[-1]) for x in t if len(x)) + margin_s
    return (t_gt >= lo) & (t_gt <= hi)


def _trajectories(rec: str, rows: list[dict[str, Any]], path: Path) -> str:
    """Top view of every variant's trajectory aligned to the ground truth (drawn over the runs' span only), and
    its error over time."""
    import matplotlib.pyplot as plt

    fig, (top, err) = plt.subplots(1, 2, figsize=(WIDTH_IN, 4.6))
    gt = _ground_truth(rows[0]["recording_path"])
    runs = []
    for r in rows:
        try:
            runs.append((r["variant"], *read_tum(Path(r["run_dir"]) / "trajectory.txt")))
        except SlamkitError:
            continue
    if gt is not None:
        inside = in_span(gt[0], [t for _, t, _ in runs])
        top.plot(gt[1][inside, 0, 3], gt[1][inside, 1, 3], "k--", lw=1.5, label="ground truth")
    for variant, t, T in runs:
        p = T[:, :3, 3]
        if gt is not None:
            i, j = associate(t, gt[0], 0.02)
            if len(i) < 3:
                continue
            S = umeyama(p[i], gt[1][j, :3, 3])
            p = p[i] @ S[:3, :3].T + S[:3, 3]
            err.plot(t[i] - t[i][0], np.linalg.norm(p - gt[1][j, :3, 3], axis=1) * 100, label=variant)
        top.plot(p[:, 0], p[:, 1], label=variant)
    top.set(title=f"{rec}: top view (x-y, m)", aspect="equal", adjustable="datalim")
    err.set(title="translation error over time", xlabel="s", ylabel="cm")
    top.legend(fontsize=7)
    return _png(fig, path)


def _per_sample(samples: dict[str, dict[Any, float]], order: list[str]) -> list[str]:
    keys = sorted({s for by in samples.values() for s in by})
    if not keys:
        return []
    out = ["<h2>ATE per sample (cm)</h2><table><tr><th class='l'>recording</th><th>start</th>"
           + "".join(f"<th>{_esc(v)}</th>" for v in order) + "</tr>"]
    for rec, start in keys:
        vals = [samples.get(v, {}).get((rec, start)) for v in order]
        best = min((v for v in vals if v is not None), default=None)
        out.append(f"<tr><td class='l'>{_esc(rec)}</td><td>{start}</td>" + "".join(
            f"<td class='{'best' if v is not None and v == best else ''}'>{_f(v)}</td>" for v in vals) + "</tr>")
    return [*out, "</table>"]


def _configs(rows: list[dict[str, Any]], order: list[str]) -> list[str]:
    import yaml

    out = ["<h2>Resolved configuration of each variant</h2>"]
    for v in order:
        cfg = next((r["config"] for r in rows if r["variant"] == v and r.get("config")), None)
        if cfg is not None:
            out.append(f"<details><summary>{_esc(v)}</summary><pre>{_esc(yaml.safe_dump(cfg, sort_keys=False))}</pre>"
                       "</details>")
    errors = [r for r in rows if r["status"] != "ok"]
    if errors:
        out.append("<h2>Failed runs</h2><table>" + "".join(
            f"<tr><td class='l'>{_esc(r['recording'])} s{r.get('start', 0)} r{r['repeat']}</td><td class='l'>"
            f"{_esc(r['variant'])}</td><td class='l err'>{_esc(r.get('error'))}</td></tr>" for r in errors) + "</table>")
    return out
