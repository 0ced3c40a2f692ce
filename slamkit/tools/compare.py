"""Side-by-side comparisons: every variant on every recording, in parallel processes, with a report.

Rows are appended to ``results.jsonl`` as runs finish, so an interrupted comparison keeps them and a rerun
with the same output folder skips them (resume). ``results.csv``, ``results.json`` and ``report.html``
(self-contained: tables and PNG plots inlined) are rebuilt from all rows at the end.
"""

from __future__ import annotations

import csv
import itertools
import json
import resource
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..contract.registry import PluginCatalog
from ..core.errors import ConfigError, SlamkitError
from ..core.text import read_yaml
from ..session.recording import open_recording
from ..session.result import stats_row
from ..session.session import Session
from .report import STAGES, slug, write_report

__all__ = ["Variant", "compare", "load_study", "parse_vary"]


@dataclass(frozen=True)
class Variant:
    name: str
    overrides: tuple[str, ...]


def parse_vary(specs: Iterable[str]) -> list[Variant]:
    """``KEY=V1,V2`` options -> the cartesian product of their values, one ``Variant`` each."""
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
    data = read_yaml(path, "study file", ConfigError)
    if not isinstance(data, dict) or not isinstance(data.get("variants"), dict):
        raise ConfigError(f"study file {path}: expected a mapping 'variants: {{name: [KEY=VALUE, ...]}}'")
    return [Variant(str(k), tuple(str(o) for o in (v or []))) for k, v in data["variants"].items()]


def _run_one(recording: str, config: str | None, variant: Variant, repeat: int, out_dir: str) -> dict[str, Any]:
    """Worker: one pipeline run in this (fresh) process; returns its results row."""
    row: dict[str, Any] = {"recording": Path(recording).name, "variant": variant.name, "repeat": repeat,
                           "run_dir": out_dir, "status": "ok", "error": None}
    t0 = time.perf_counter()
    try:
        session = Session.open(recording, config=config, overrides=[*variant.overrides, "pipeline.progress=false"])
        result = session.run(out_dir, progress=False)
        row.update(stats_row(result.stats, STAGES))
        if result.error:
            row.update(status="failed", error=result.error)
    except SlamkitError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a crash in one run is a row, and the comparison goes on
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    row["total_s"] = round(time.perf_counter() - t0, 2)
    row["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    return row


def _validate(recordings: list[str], variants: list[Variant], config: str | None) -> None:
    """Every variant must resolve before anything runs: a wrong key fails now, listing the valid keys."""
    catalog = PluginCatalog()
    for rec in recordings:
        recording = open_recording(rec, catalog=catalog)
        for var in variants:
            try:
                Session.open(recording, config=config, overrides=var.overrides, catalog=catalog)
            except ConfigError as exc:
                raise ConfigError(f"variant {var.name!r}: {exc}") from None


def _key(row: dict[str, Any]) -> tuple[str, str, int]:
    return row["recording"], row["variant"], int(row["repeat"])


def compare(
    recordings: list[str], variants: list[Variant], output: Path, config: str | None = None, repeat: int = 1,
    jobs: int = 1, echo: Callable[[str], Any] = print,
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
        run_dir = output / "runs" / slug(f"{key[0]}__{var.name}__r{k}")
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
