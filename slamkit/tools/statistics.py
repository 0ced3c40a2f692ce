"""A comparison's statistics: each variant over the paired samples (a recording from a start frame), the paired
tests that say whether two variants differ, the runtime measured the same way for all, and what each variant
changes in the configuration.

Runs are deterministic, so repeats measure only the spread of the timings; what decides between variants is the
spread over samples. A pair of variants is compared on the samples both tracked, with the Wilcoxon signed-rank
test (two-sided, exact for small samples), and the p-values of all pairs are adjusted with Holm's method, so
that many pairs do not make a difference by chance; Friedman's test over the samples all variants tracked says
whether they differ at all (Demsar 2006, "Statistical comparisons of classifiers over multiple data sets").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ConfigDiff", "PairTest", "VariantSummary", "config_diffs", "friedman", "pairwise", "reference_lines",
           "sample_ates", "samples_needed", "summarize"]

#: keys a comparison sets itself on every run: not a difference between variants
OWN_KEYS = ("source.path", "source.start", "pipeline.progress")

Sample = tuple[str, int]  # (recording, start)


@dataclass
class VariantSummary:
    variant: str
    samples: int  # (recording, start) samples with an ATE
    failed: int  # runs that failed
    ate: dict[str, float] = field(default_factory=dict)  # mean, std, median, min, max (cm)
    ate_odometry_mean: float | None = None
    rpe_frame_cm_mean: float | None = None
    lost: int = 0  # frames lost over all samples (first repeat)
    proc_ms: dict[str, float] = field(default_factory=dict)  # p50, p95, mean over every frame of every run
    stage_mean_ms: dict[str, float] = field(default_factory=dict)
    peak_rss_mb: float | None = None  # the largest of its runs
    rank: int = 0


@dataclass(frozen=True)
class PairTest:
    a: str
    b: str
    n: int  # samples both have
    mean_diff_cm: float  # a - b
    p: float | None
    p_holm: float | None = None
    verdict: str = ""
    lower_a: int = 0  # samples on which a's ATE is the lower


def _ok(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r.get("status") == "ok"]


def sample_ates(rows: list[dict[str, Any]]) -> dict[str, dict[Sample, float]]:
    """variant -> (recording, start) -> ATE (cm; the median over repeats, which are equal for a deterministic run)."""
    acc: dict[str, dict[Sample, list[float]]] = {}
    for r in _ok(rows):
        if r.get("ate_cm") is not None:
            acc.setdefault(r["variant"], {}).setdefault((r["recording"], int(r.get("start", 0))), []).append(r["ate_cm"])
    return {v: {s: float(np.median(a)) for s, a in by.items()} for v, by in acc.items()}


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 3) if values else None


def _summary(variant: str, rows: list[dict[str, Any]], ates: dict[Sample, float]) -> VariantSummary:
    mine = [r for r in rows if r["variant"] == variant]
    ok = _ok(mine)
    first = [r for r in ok if r.get("repeat", 0) == 0]
    s = VariantSummary(variant, len(ates), len(mine) - len(ok))
    if ates:
        a = np.array(list(ates.values()))
        s.ate = {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
                 "median": float(np.median(a)), "min": float(a.min()), "max": float(a.max())}
    s.ate_odometry_mean = _mean([r["ate_odometry_cm"] for r in first if r.get("ate_odometry_cm") is not None])
    s.rpe_frame_cm_mean = _mean([r["rpe_frame_cm"] for r in first if r.get("rpe_frame_cm") is not None])
    s.lost = int(sum(r.get("lost") or 0 for r in first))
    proc = np.array([t for r in ok for t in r.get("proc_ms") or []])
    if proc.size:
        s.proc_ms = {"p50": float(np.median(proc)), "p95": float(np.percentile(proc, 95)), "mean": float(proc.mean())}
    weights = [(len(r.get("proc_ms") or []), r.get("stage_mean_ms") or {}) for r in ok]
    total = sum(n for n, _ in weights)
    if total:
        stages = {k for _, m in weights for k in m}
        s.stage_mean_ms = {k: sum(n * m.get(k, 0.0) for n, m in weights) / total for k in sorted(stages)}
    rss = [r["peak_rss_mb"] for r in ok if r.get("peak_rss_mb") is not None]
    s.peak_rss_mb = max(rss) if rss else None
    return s


def summarize(rows: list[dict[str, Any]], order: list[str]) -> list[VariantSummary]:
    """One summary per variant, ranked: those that never failed first, then by mean ATE over their samples."""
    ates = sample_ates(rows)
    out = [_summary(v, rows, ates.get(v, {})) for v in order]
    ranked = sorted(out, key=lambda s: (s.failed > 0, s.ate.get("mean", float("inf"))))
    for i, s in enumerate(ranked, 1):
        s.rank = i
    return ranked


def _holm(tests: list[PairTest]) -> list[float | None]:
    """Holm's step-down adjustment of the pairs' p-values (None where a pair has no test)."""
    idx = sorted((i for i, t in enumerate(tests) if t.p is not None), key=lambda i: tests[i].p or 0.0)
    m, running = len(idx), 0.0
    adjusted: list[float | None] = [None] * len(tests)
    for k, i in enumerate(idx):
        running = max(running, min(1.0, (m - k) * (tests[i].p or 0.0)))
        adjusted[i] = running
    return adjusted


def _test(a: str, b: str, xa: dict[Sample, float], xb: dict[Sample, float]) -> PairTest:
    from scipy.stats import wilcoxon

    common = sorted(set(xa) & set(xb))
    d = np.array([xa[s] - xb[s] for s in common])
    mean = float(d.mean()) if d.size else 0.0
    nonzero = int(np.count_nonzero(d))
    lower = int((d < 0).sum())
    if nonzero == 0:
        return PairTest(a, b, len(common), mean, 1.0 if common else None, lower_a=lower)
    p = float(wilcoxon(d[d != 0]).pvalue) if nonzero > 1 else 1.0
    return PairTest(a, b, len(common), mean, p, lower_a=lower)


def samples_needed(pairs: int, alpha: float) -> int:
    """The fewest samples on which a pair can be significant at ``alpha`` after Holm over ``pairs`` pairs: the
    smallest two-sided signed-rank p on n samples is 2 / 2^n, and Holm multiplies the smallest p by the pairs."""
    n = 1
    while 2.0 / 2**n * pairs >= alpha:
        n += 1
    return n


def pairwise(rows: list[dict[str, Any]], order: list[str], alpha: float = 0.05) -> list[PairTest]:
    """Every pair of variants, on the samples both have: mean ATE difference, Wilcoxon p, Holm-adjusted p, verdict."""
    ates = sample_ates(rows)
    tests = [_test(a, b, ates.get(a, {}), ates.get(b, {})) for a, b in itertools.combinations(order, 2)]
    need = samples_needed(len(tests), alpha)
    out = []
    for t, p_holm in zip(tests, _holm(tests)):
        lower = f"{t.a} lower on {t.lower_a} of {t.n} samples"
        if t.p is None or t.n == 0:
            verdict = "no sample in common"
        elif t.n < need:
            verdict = (f"too few samples to tell ({lower}; n={t.n} gives p >= {2.0 / 2 ** t.n:.3g}, and "
                       f"{len(tests)} pair(s) need {need} samples to reach {alpha} after Holm)")
        elif p_holm is not None and p_holm < alpha:
            verdict = f"{t.b if t.mean_diff_cm > 0 else t.a} is better (p={p_holm:.3g} after Holm; {lower})"
        else:
            verdict = f"no significant difference (p={p_holm:.3g} after Holm; {lower})"
        out.append(PairTest(t.a, t.b, t.n, t.mean_diff_cm, t.p, p_holm, verdict, t.lower_a))
    return out


def friedman(rows: list[dict[str, Any]], order: list[str]) -> tuple[int, float, float] | None:
    """Friedman's test over the samples every variant tracked (do the variants differ at all?): (samples,
    statistic, p); None with fewer than 3 variants or 2 such samples. Unlike the pairs, it is one test."""
    from scipy.stats import friedmanchisquare

    ates = sample_ates(rows)
    have = [ates.get(v, {}) for v in order]
    common = sorted(set.intersection(*(set(h) for h in have))) if have else []
    if len(order) < 3 or len(common) < 2:
        return None
    result = friedmanchisquare(*([h[s] for s in common] for h in have))
    return len(common), float(result.statistic), float(result.pvalue)


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flat(item, f"{prefix}{key}.").items()} or {prefix[:-1]: {}}
    if isinstance(value, list) and any(isinstance(v, dict) for v in value):
        return {k: v for i, item in enumerate(value) for k, v in _flat(item, f"{prefix}{i}.").items()}
    return {prefix[:-1]: value}


@dataclass(frozen=True)
class ConfigDiff:
    """How a variant's resolved configuration differs from the first variant's: the keys both have that differ
    (``changed``: key, first's, its), and the keys only its plugins have (``own``: key, its value) - a changed
    ``type`` brings the new plugin's own settings at their defaults."""

    changed: list[tuple[str, Any, Any]]
    own: list[tuple[str, Any]]


def config_diffs(rows: list[dict[str, Any]], order: list[str]) -> dict[str, ConfigDiff]:
    """variant -> how its resolved configuration differs from the first variant's."""
    configs: dict[str, dict[str, Any]] = {}
    for r in rows:
        if r.get("config") and r["variant"] not in configs:
            configs[r["variant"]] = {k: v for k, v in _flat(r["config"]).items() if k not in OWN_KEYS}
    if not order or order[0] not in configs:
        return {}
    base = configs[order[0]]
    out = {}
    for v in order[1:]:
        cfg = configs.get(v)
        if cfg is not None:
            out[v] = ConfigDiff([(k, base[k], cfg[k]) for k in sorted(set(base) & set(cfg)) if base[k] != cfg[k]],
                                [(k, cfg[k]) for k in sorted(set(cfg) - set(base))])
    return out


def reference_lines(reference: dict[str, Any], ranked: list[VariantSummary], tests: list[PairTest]) -> list[str]:
    """What a study's reference (a publication's finding) says, beside what was measured: which of its variants
    ranks first by accuracy and by runtime, and whether that agrees."""
    among = [str(v) for v in reference.get("among") or [s.variant for s in ranked]]
    mine = [s for s in ranked if s.variant in among and s.ate]
    lines = [f"{reference.get('title', 'The reference')}: {reference.get('says', '').strip()}"]
    best = reference.get("best")
    if not mine:
        return [*lines, "None of its variants has an ATE here."]
    by_ate = sorted(mine, key=lambda s: s.ate["mean"])
    by_time = sorted((s for s in mine if s.proc_ms), key=lambda s: s.proc_ms["p50"])
    lines.append("Measured here, by mean ATE: " + ", ".join(f"{s.variant} {s.ate['mean']:.2f} cm" for s in by_ate) + ".")
    if by_time:
        lines.append("By processing time per frame (p50): " + ", ".join(f"{s.variant} {s.proc_ms['p50']:.1f} ms"
                                                                       for s in by_time) + ".")
    if best:
        top = by_ate[0].variant
        other = top if top != best else (by_ate[1].variant if len(by_ate) > 1 else best)
        sig = [t for t in tests if {t.a, t.b} == {best, other} and best != other]
        told = bool(sig) and " is better " in sig[0].verdict
        if not sig:
            agree = "agrees" if top == best else "does not agree"
        elif told:  # the pair's test tells them apart
            agree = "agrees, and the difference is significant" if top == best else "does not agree, significantly"
        else:  # a ranking by means that the samples cannot confirm is no verdict on the reference
            agree = "can neither confirm nor contradict it"
        detail = f" ({best} against {other}: {sig[0].verdict})" if sig else ""
        lines.append(f"The reference's best, {best}, is {'first' if top == best else f'not first: {top} is'} by "
                     f"mean accuracy here; this {agree}{detail}.")
        if by_time:
            fastest = by_time[0].variant
            lines.append(f"By runtime, {fastest} is fastest here; {best} is "
                         f"{[s.variant for s in by_time].index(best) + 1 if best in [s.variant for s in by_time] else '-'}"
                         f" of {len(by_time)}.")
    return lines
