"""Where a comparison's runs execute: local processes, or tasks on a Ray cluster.

Every run is a ``Task`` and gives one results row. Both executors run the same ``run_task``, so a row does not
depend on where it ran; a run that fails or crashes is a row with its error, and the sweep goes on.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import resource
import shutil
import socket
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError, SlamkitError
from ..session.result import stats_row
from ..session.session import Session
from .report import STAGES

__all__ = ["LocalExecutor", "RayExecutor", "Task", "failed_row", "run_task", "task_overrides"]


@dataclass(frozen=True)
class Task:
    """One run of a comparison: a variant on a recording from a start frame, the ``repeat``-th time."""

    recording: str  # its absolute path on the machine that plans the comparison
    label: str  # its name in tables
    start: int
    variant: str
    overrides: tuple[str, ...]
    repeat: int
    run_dir: str
    config: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, int, str, int]:
        return self.recording, self.start, self.variant, self.repeat

    def row(self) -> dict[str, Any]:
        return {"recording": self.label, "recording_path": self.recording, "start": self.start, "variant": self.variant,
                "repeat": self.repeat, "run_dir": self.run_dir, "status": "ok", "error": None, **self.meta}


def _reset_peak_rss() -> None:
    """Linux: the process's peak resident memory starts again from now (a reused worker's earlier runs do not
    count); elsewhere the peak is the process's."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _peak_rss_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            found = re.search(r"VmHWM:\s+(\d+) kB", fh.read())
        if found:
            return int(found.group(1)) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def task_overrides(task: Task) -> list[str]:
    """The overrides a task's run is opened with: its variant's, its start frame, no progress bar."""
    return [*task.overrides, *([f"source.start={task.start}"] if task.start else []), "pipeline.progress=false"]


def run_task(task: Task, recording: str | None = None, out_dir: str | None = None) -> dict[str, Any]:
    """One pipeline run in this process (``recording``/``out_dir``: where they are here, if not the task's); its
    results row: the run's table row, its resolved config, every frame's processing milliseconds and the mean
    milliseconds per stage (decoding excluded: it runs in the reader thread), peak memory."""
    row = task.row()
    row.update(host=socket.gethostname(), pid=os.getpid())
    _reset_peak_rss()
    t0 = time.perf_counter()
    try:
        session = Session.open(recording or task.recording, config=task.config, overrides=task_overrides(task))
        row["config"] = session.config.to_dict()
        result = session.run(out_dir or task.run_dir, progress=False, overwrite=True, log=lambda _text: None)
        row.update(stats_row(result.stats, STAGES))
        records = [r["timings_ms"] for r in result.stats.get("per_frame", []) if "total" in r.get("timings_ms", {})]
        row["proc_ms"] = [round(t["total"], 3) for t in records]
        row["stage_mean_ms"] = {s: round(sum(t.get(s, 0.0) for t in records) / len(records), 3)
                                for s in STAGES if s != "total"} if records else {}
        if result.error:
            row.update(status="failed", error=result.error)
    except SlamkitError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a crash in one run is a row, and the comparison goes on
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    row["total_s"] = round(time.perf_counter() - t0, 2)
    row["peak_rss_mb"] = round(_peak_rss_mb(), 1)
    return row


def _mark(marks: Path, task: Task) -> Path:
    return marks / hashlib.sha1(repr(task.key).encode()).hexdigest()


def _marked(run: Callable[[Task], dict[str, Any]], task: Task, marks: Path) -> dict[str, Any]:
    """``run(task)`` in a worker, a mark file telling the planner it had started until it ends."""
    mark = _mark(marks, task)
    mark.touch()
    try:
        return run(task)
    finally:
        mark.unlink(missing_ok=True)


def failed_row(task: Task, error: str) -> dict[str, Any]:
    """The row of a task that gave none (its worker died, the cluster lost it)."""
    return {**task.row(), "status": "failed", "error": error}


class LocalExecutor:
    """``jobs`` processes on this machine, a fresh one per run (Python >= 3.11), so each row's memory is its own.

    A worker that dies (out of memory, a signal) breaks Python's process pool and every run still in it: the runs
    that had started then are run again one at a time, and the one whose worker dies alone is the failed row (the
    others, and those that had not started, go on in a new pool). ``run`` is the function that runs a task."""

    name = "local"

    def __init__(self, jobs: int, run: Callable[[Task], dict[str, Any]] = run_task) -> None:
        self.jobs, self._run = jobs, run

    def run(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        with tempfile.TemporaryDirectory(prefix="slamkit-compare-") as tmp:
            marks = Path(tmp)
            queue, suspects = list(tasks), list[Task]()
            while queue or suspects:
                alone = bool(suspects)
                batch = [suspects.pop(0)] if alone else queue
                left = yield from self._pool(batch, 1 if alone else self.jobs, marks)
                if not alone:
                    queue = []
                if not left:
                    continue
                started = [t for t in left if _mark(marks, t).exists()] or left[:1]
                for t in started:
                    _mark(marks, t).unlink(missing_ok=True)
                if alone:
                    yield failed_row(batch[0], "the worker process died (out of memory or killed): it died again when "
                                     "the run was run alone")
                else:
                    suspects += started
                    queue = [t for t in left if t not in started]

    def _pool(self, tasks: list[Task], jobs: int, marks: Path) -> Generator[dict[str, Any], None, list[Task]]:
        """The rows of ``tasks`` run in one pool; the tasks left without a row when the pool broke."""
        fresh: dict[str, Any] = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}  # 3.10 reuses workers
        left = list(tasks)
        with ProcessPoolExecutor(max_workers=jobs, **fresh) as pool:
            pending: dict[Future[dict[str, Any]], Task] = {pool.submit(_marked, self._run, t, marks): t for t in tasks}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = pending.pop(fut)
                    try:
                        row = fut.result()
                    except BrokenProcessPool:
                        continue
                    except Exception as exc:  # (the task could not be handed to a worker)
                        row = failed_row(task, f"the run could not start: {type(exc).__name__}: {exc}")
                    left.remove(task)
                    yield row
        return left

    def close(self) -> None:
        pass


def _pack(path: Path) -> bytes:
    """A recording (a folder or a file) as one tar archive, to ship to workers without a shared file system."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(str(path), arcname=path.name)
    return buf.getvalue()


def _unpacked(name: str, blob: bytes) -> str:
    """Where a shipped recording lies on this worker: unpacked once per machine, into a folder named by its
    content, so that concurrent tasks neither unpack it twice into one place nor read a half-unpacked one."""
    digest = hashlib.sha1(blob).hexdigest()[:16]
    root = Path(tempfile.gettempdir()) / "slamkit-recordings" / digest
    if not (root / name).exists():
        root.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{digest}-"))
        with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
            if hasattr(tarfile, "data_filter"):  # Python >= 3.10.12: no member may leave the folder
                tar.extractall(tmp, filter="data")
            else:  # pragma: no cover - the archive is our own _pack's
                tar.extractall(tmp)
        try:
            tmp.rename(root)
        except OSError:  # another task unpacked it first
            shutil.rmtree(tmp, ignore_errors=True)
    return str(root / name)


def _ray_task(task: Task, blob: bytes | None) -> tuple[dict[str, Any], dict[str, bytes]]:
    """A run on a Ray worker, into a folder of its own there; the row and the run's files come back."""
    recording = _unpacked(Path(task.recording).name, blob) if blob is not None else None
    with tempfile.TemporaryDirectory(prefix="slamkit-run-") as tmp:
        row = run_task(task, recording, tmp)
        files = {p.name: p.read_bytes() for p in Path(tmp).iterdir() if p.is_file()}
    return row, files


class RayExecutor:
    """Each task a Ray task (``cpus_per_task`` CPUs): on the cluster at ``address``, else on a Ray started here with
    ``jobs`` CPUs. Recordings are read from their paths (a file system the workers share) or, with ``ship``, sent
    once each through the object store. Each run's files come back into its run folder here."""

    name = "ray"

    def __init__(self, jobs: int, address: str | None = None, cpus_per_task: float = 1.0, ship: bool = False) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray needs Ray: pip install 'slamkit[ray]'") from None
        self.ray, self.cpus, self.ship = ray, cpus_per_task, ship
        self._started = not ray.is_initialized()
        if self._started:
            try:
                ray.init(address=address, num_cpus=None if address else jobs, include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise ConfigError(f"--address {address}: no Ray cluster to join ({exc})") from None

    def run(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        ray = self.ray
        blobs = {rec: ray.put(_pack(Path(rec))) for rec in {t.recording for t in tasks}} if self.ship else {}
        remote = ray.remote(num_cpus=self.cpus, max_retries=0)(_ray_task)
        pending = {remote.remote(t, blobs.get(t.recording)): t for t in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    row, files = ray.get(ref)
                except Exception as exc:  # the task's worker died or the cluster lost it
                    yield failed_row(task, f"the Ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0]}")
                    continue
                out = Path(task.run_dir)
                out.mkdir(parents=True, exist_ok=True)
                for name, data in files.items():
                    (out / name).write_bytes(data)
                yield {**row, "run_dir": task.run_dir}

    def close(self) -> None:
        if self._started:
            self.ray.shutdown()
