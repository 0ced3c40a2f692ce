"""Side-by-side comparisons: every variant on every recording from every start frame, on local processes or a Ray
cluster, with statistics and a report.

A variant changes only what it names (the config's layering keeps the rest). Rows are appended to
``results.jsonl`` as runs finish, so an interrupted comparison keeps them and a rerun with the same output folder
runs only what is missing (resume; failed runs are run again). A row is resumed only where its resolved config is
the one the run would have now (another ``--config``, a changed default): the others are run again and their
rows dropped. ``results.csv``, ``results.json`` and ``report.html`` are rebuilt from all rows at the end.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import yaml

from ..contract.registry import PluginCatalog
from ..core.errors import ConfigError, DataError
from ..core.text import read_yaml
from ..io.files import replacing
from ..session.recording import open_recording
from ..session.session import Session
from .executors import LocalExecutor, RayExecutor, Task, task_overrides
from .report import slug, write_report

__all__ = ["Plan", "Study", "Variant", "compare", "load_study", "make_executor", "parse_vary", "recording_labels"]


@dataclass(frozen=True)
class Variant:
    name: str
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class Study:
    """A study file: named variants, optionally the base pipeline they share and a reference finding to compare
    with (``reference: {title, says, best, among}``)."""

    variants: list[Variant]
    config: Path | dict[str, Any] | None = None
    reference: dict[str, Any] | None = None


@dataclass(frozen=True)
class Plan:
    """What a comparison runs: each variant on each recording from each start frame, ``repeat`` times."""

    recordings: tuple[str, ...]
    variants: tuple[Variant, ...]
    output: Path
    config: str | None = None
    starts: tuple[int, ...] = (0,)
    repeat: int = 1
    reference: dict[str, Any] | None = None
    alpha: float = 0.05
    notes: dict[str, Any] = field(default_factory=dict)


class Executor(Protocol):
    name: str

    def run(self, tasks: list[Task]) -> Iterable[dict[str, Any]]: ...

    def close(self) -> None: ...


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


def load_study(path: Path) -> Study:
    """A study file: ``variants: {name: [KEY=VALUE, ...]}``, and optionally ``config:`` (a pipeline file relative
    to the study file, or the pipeline itself as a mapping) and ``reference:``."""
    data = read_yaml(path, "study file", ConfigError)
    if not isinstance(data, dict) or not isinstance(data.get("variants"), dict) or not data["variants"]:
        raise ConfigError(f"study file {path}: expected a mapping 'variants: {{name: [KEY=VALUE, ...]}}'")
    variants = []
    for name, overrides in data["variants"].items():
        if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
            raise ConfigError(f"study file {path}: variant {name!r} must be a list of KEY=VALUE strings")
        variants.append(Variant(str(name), tuple(overrides)))
    config = data.get("config")
    if isinstance(config, str):
        config = (path.parent / config).resolve()
        if not config.is_file():
            raise ConfigError(f"study file {path}: its config {config} does not exist")
    elif config is not None and not isinstance(config, dict):
        raise ConfigError(f"study file {path}: config must be a file name or a pipeline mapping")
    reference = data.get("reference")
    if reference is not None and not isinstance(reference, dict):
        raise ConfigError(f"study file {path}: reference must be a mapping (title, says, best, among)")
    return Study(variants, config, reference)


def recording_labels(paths: Iterable[str]) -> dict[str, str]:
    """Absolute path -> the shortest tail of it that tells the recordings apart (two ``rgbd`` folders in different
    places become ``a/rgbd`` and ``b/rgbd``)."""
    absolute = [str(Path(p).resolve()) for p in paths]
    labels = {}
    for p in absolute:
        parts = Path(p).parts
        for n in range(1, len(parts) + 1):
            tail = "/".join(parts[-n:])
            if sum(1 for q in absolute if q == p or q.endswith("/" + tail)) == absolute.count(p):
                labels[p] = tail
                break
    return labels


def make_executor(kind: str, jobs: int, address: str | None = None, cpus_per_task: float = 1.0,
                  ship: bool = False) -> Executor:
    if jobs < 1:
        raise ConfigError(f"--jobs {jobs}: at least one job")
    if cpus_per_task <= 0:
        raise ConfigError(f"--cpus-per-task {cpus_per_task}: must be positive")
    if kind == "local":
        if address or ship:
            raise ConfigError("--address and --ship are for --executor ray")
        return LocalExecutor(jobs)
    if kind == "ray":
        return RayExecutor(jobs, address, cpus_per_task, ship)
    raise ConfigError(f"--executor {kind!r}: local or ray")


def _validate(plan: Plan, catalog: PluginCatalog) -> None:
    """Every variant must resolve on every recording before anything runs: a wrong key fails now, naming it."""
    if plan.repeat < 1:
        raise ConfigError(f"--repeat {plan.repeat}: at least one run per variant")
    if not plan.starts or min(plan.starts) < 0:
        raise ConfigError(f"--starts {list(plan.starts)}: frame indices from 0")
    if len({v.name for v in plan.variants}) < len(plan.variants):
        raise ConfigError("two variants have one name; name them apart")
    for rec in plan.recordings:
        if not Path(rec).exists():
            raise ConfigError(f"recording {rec} does not exist")
        recording = open_recording(rec, catalog=catalog)
        for var in plan.variants:
            starts = [f"source.start={max(plan.starts)}"] if max(plan.starts) else []
            try:
                Session.open(recording, config=plan.config, overrides=[*var.overrides, *starts], catalog=catalog)
            except ConfigError as exc:
                raise ConfigError(f"variant {var.name!r}: {exc}") from None


def _tasks(plan: Plan) -> list[Task]:
    labels = recording_labels(plan.recordings)
    tasks = []
    for rec, start, var, k in itertools.product(labels, plan.starts, plan.variants, range(plan.repeat)):
        where = f"{slug(labels[rec])}-{hashlib.sha1(rec.encode()).hexdigest()[:6]}"  # unique per path, not per name
        run_dir = plan.output / "runs" / where / f"{slug(var.name)}__s{start}__r{k}"
        tasks.append(Task(rec, labels[rec], start, var.name, var.overrides, k, str(run_dir), plan.config))
    return tasks


def read_log(log: Path, echo: Callable[[str], Any]) -> list[dict[str, Any]]:
    """The rows of ``results.jsonl``: a last line cut short (a comparison killed while writing it) is dropped, said
    and run again; a damaged line before it is an error naming it."""
    if not log.exists():
        return []
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    rows = []
    for n, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or not {"recording_path", "variant", "repeat", "status"} <= set(row):
                raise ValueError("not a results row")
        except ValueError as exc:
            if n < len(lines):
                raise DataError(f"{log}: line {n} is damaged ({exc}); delete that line to run it again, or use another "
                                "-o") from None
            echo(f"{log}: its last line was cut short (a comparison stopped while writing it); that run is run again")
            with replacing(log) as tmp:
                tmp.write_text("".join(f"{line}\n" for line in lines[:-1]))
            break
        rows.append(row)
    return rows


def _key(row: dict[str, Any]) -> tuple[str, int, str, int]:
    return row["recording_path"], int(row.get("start", 0)), row["variant"], int(row["repeat"])


def compare(plan: Plan, executor: Executor, echo: Callable[[str], Any] = print, progress: bool = True) -> list[dict[str, Any]]:
    """Run what ``plan`` lists and is not in its output folder yet; every row, and the tables and report."""
    catalog = PluginCatalog()
    plan = _absolute(plan)
    _validate(plan, catalog)
    plan.output.mkdir(parents=True, exist_ok=True)
    log = plan.output / "results.jsonl"
    wanted = {t.key: t for t in _tasks(plan)}
    kept = _same_config(read_log(log, echo), wanted, catalog, log, echo)
    rows = [r for r in kept if r["status"] == "ok"]
    done = {_key(r) for r in rows}
    todo = [t for k, t in wanted.items() if k not in done]
    if rows or len(kept) > len(rows):
        echo(f"resuming: {len(rows)} runs done in {log}, {len(kept) - len(rows)} failed ones run again, "
             f"{len(todo)} to run")
    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="run", disable=not progress, leave=False)
    finished = 0
    try:
        with open(log, "a") as fh:
            for row in executor.run(todo) if todo else []:
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                rows.append(row)
                finished += 1
                bar.update()
                ate = f"ATE {row['ate_cm']:.2f} cm" if row.get("ate_cm") is not None else row.get("error") or ""
                bar.write(f"[{finished}/{len(todo)}] {row['recording']} s{row['start']} | {row['variant']} | "
                          f"r{row['repeat']}: {row['status']} {ate}")
    finally:
        bar.close()
        executor.close()
        if rows:
            write_tables(rows, plan.output)
            write_report(rows, plan, executor.name)
    return rows


def _same_config(logged: list[dict[str, Any]], wanted: dict[tuple[str, int, str, int], Task], catalog: PluginCatalog,
                 log: Path, echo: Callable[[str], Any]) -> list[dict[str, Any]]:
    """The logged rows of ``wanted`` runs made with the config those runs resolve to now. Rows of wanted runs made
    with another are said, and dropped from ``log`` (their runs are run again into the same folders)."""
    expected: dict[tuple[str, int, str], str] = {}

    def fingerprint(config: Any) -> str:  # (where the recording is read from is the row's key, not its config)
        if isinstance(config, dict) and isinstance(config.get("source"), dict):
            config = {**config, "source": {k: v for k, v in config["source"].items() if k != "path"}}
        return hashlib.sha1(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()

    kept: list[dict[str, Any]] = []
    stale: set[int] = set()  # (the rows themselves: a run's key may have a row of each config)
    for row in logged:
        task = wanted.get(_key(row))
        if task is None:
            continue
        which = (task.recording, task.start, task.variant)
        if which not in expected:
            session = Session.open(task.recording, config=task.config, overrides=task_overrides(task), catalog=catalog)
            expected[which] = fingerprint(session.config.to_dict())
        if fingerprint(row.get("config")) == expected[which]:
            kept.append(row)
        else:
            stale.add(id(row))
    if stale:
        echo(f"{len(stale)} run(s) in {log} were made with another config than this comparison's: they are run again")
        with replacing(log) as tmp:
            tmp.write_text("".join(json.dumps(r) + "\n" for r in logged if id(r) not in stale))
    return kept


def _absolute(plan: Plan) -> Plan:
    from dataclasses import replace

    return replace(plan, recordings=tuple(str(Path(r).resolve()) for r in plan.recordings),
                   config=str(Path(plan.config).resolve()) if plan.config else None)


def base_config_file(study: Study, output: Path) -> str | None:
    """The study's base pipeline as a file: its own, or its inline mapping written into the output folder."""
    if isinstance(study.config, dict):
        output.mkdir(parents=True, exist_ok=True)
        path = output / "base.yaml"
        path.write_text(yaml.safe_dump(study.config, sort_keys=False))
        return str(path)
    return str(study.config) if study.config else None


#: columns that hold lists or mappings: in results.json, not in results.csv
NESTED = ("config", "proc_ms", "stage_mean_ms")


def write_tables(rows: list[dict[str, Any]], output: Path) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols and c not in NESTED]
    with replacing(output / "results.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    with replacing(output / "results.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=1))
