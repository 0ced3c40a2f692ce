"""A pipeline run: source -> odometry -> trajectory, stats and sinks in an output folder.

Everything is written as it is computed (the trajectory line by line) and ``stats.json`` is written
however the run ends (finished, Ctrl-C, or an error), so nothing already computed is lost.
"""

from __future__ import annotations

import itertools
import json
import queue
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .config import ResolvedConfig
from .errors import SlamkitError, SourceError
from .evaluation import absolute_trajectory_error, evaluate
from .mapping import Mapper
from .pipeline import Odometry
from .registry import PluginCatalog
from .stages import Sink
from .trajectory import TrajectoryWriter

__all__ = ["RunSummary", "default_output_dir", "detect_source", "run_pipeline"]

STAGES = ("decode", "decode_wait", "preprocess", "features", "flow", "matching", "estimation", "icp_prepare", "icp",
          "revisit", "backend", "relocalization")


class _Prefetcher:
    """Decodes frames in a reader thread, a few ahead, so decoding overlaps processing (OpenCV's decoders
    release the GIL). Errors are re-raised in the consumer, after the frames read before them."""

    _END = object()

    def __init__(self, frames: Iterator[Any], depth: int = 4) -> None:
        self._q: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(frames,), name="slamkit-reader", daemon=True)
        self._thread.start()

    def _run(self, frames: Iterator[Any]) -> None:
        try:
            timed = _timed(frames)
            while not self._stop.is_set():
                frame = next(timed, self._END)
                self._put(frame)
                if frame is self._END:
                    return
        except BaseException as exc:  # handed to the consumer
            self._put(exc)

    def _put(self, item: Any) -> None:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self) -> _Prefetcher:
        return self

    def __next__(self) -> Any:
        item = self._q.get()
        if item is self._END:
            raise StopIteration
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _timed(frames: Iterator[Any]) -> Iterator[Any]:
    """The frames, each stamped with the milliseconds it took to read and decode (``meta["decode_ms"]``)."""
    while True:
        t0 = time.perf_counter()
        frame = next(frames, None)
        if frame is None:
            return
        frame.meta["decode_ms"] = (time.perf_counter() - t0) * 1e3
        yield frame


def detect_source(catalog: PluginCatalog, path: Path) -> str:
    """Name of the source plugin that can open ``path``; an error lists what the sources accept."""
    if not path.exists():
        raise SourceError(f"recording {path} does not exist")
    hits = [info.name for info in catalog.registry("source") if info.cls.probe(path)]  # type: ignore[attr-defined]
    if not hits:
        names = ", ".join(catalog.registry("source").names())
        raise SourceError(
            f"no source plugin recognizes {path} (sources: {names}); for a TUM folder it needs rgb.txt "
            "and depth.txt, or name the source with --set source.type=NAME"
        )
    return hits[0]


def default_output_dir(root: Path = Path("runs")) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = root / stamp
    n = 1
    while out.exists():
        n += 1
        out = root / f"{stamp}-{n}"
    return out


@dataclass
class RunSummary:
    output_dir: Path
    frames: int = 0
    tracked: int = 0
    lost: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    dropped: int = 0
    error: str | None = None
    stage_ms: dict[str, dict[str, float]] = field(default_factory=dict)
    evaluation: dict[str, Any] | None = None
    mapping: dict[str, Any] | None = None

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def lines(self) -> list[str]:
        out = [
            f"{self.frames} frames: {self.tracked} tracked, {self.lost} lost, {self.fps:.1f} frames/s "
            f"({self.wall_s:.1f} s)" + (f", {self.dropped} dropped to keep up" if self.dropped else "")
            + (" [interrupted]" if self.interrupted else ""),
        ]
        if self.stage_ms:
            parts = [f"{k} {v['median']:.1f}" for k, v in self.stage_ms.items() if k != "total"]
            out.append("median ms/frame: " + ", ".join(parts) + f"; total {self.stage_ms['total']['median']:.1f}")
        if self.mapping and "error" in self.mapping:
            out.append(f"mapping failed ({self.mapping['error']}): trajectory.txt holds the odometry chain, and no map "
                       "or graph was written")
        if self.mapping and "keyframes" in self.mapping:
            m = self.mapping
            out.append(f"{m['keyframes']} keyframes, {m['loops_accepted']} loop closures, map {m['map_points']} points")
            apart = [g["segment"] for g in m["segments"] if not g["in_map"]]
            if len(m["segments"]) > 1:
                n = len(m["segments"]) - 1
                out.append(f"tracking restarted {'once' if n == 1 else f'{n} times'} after it stayed lost: "
                           + (f"segments {apart} are not joined to the map (placed only where tracking was lost; "
                              "map_segment*.ply)" if apart else "every segment was joined to the map by a verified edge"))
        if self.evaluation and "ate" in self.evaluation:
            a, o = self.evaluation["ate"], self.evaluation["ate_odometry"]
            out.append(f"ATE vs ground truth: RMSE {a['rmse_m'] * 100:.2f} cm optimized, {o['rmse_m'] * 100:.2f} cm odometry "
                       f"over {a['n_pairs']} poses")
            if "ate_in_map" in self.evaluation:
                m = self.evaluation["ate_in_map"]
                out.append(f"ATE of the frames in the map alone: {m['rmse_m'] * 100:.2f} cm over {m['n_pairs']} poses")
        if self.error:
            out.append(f"stopped on error: {self.error}")
        out.append(f"outputs in {self.output_dir}")
        return out


def _stage_stats(records: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for stage in (*STAGES, "total"):
        vals = np.array([r["timings_ms"][stage] for r in records if stage in r.get("timings_ms", {})])
        if vals.size:
            out[stage] = {
                "median": float(np.median(vals)),
                "p95": float(np.percentile(vals, 95)),
                "mean": float(vals.mean()),
            }
    return out


def run_pipeline(config: ResolvedConfig, output_dir: Path, progress: bool | None = None) -> RunSummary:
    output_dir.mkdir(parents=True, exist_ok=True)
    config.dump(output_dir / "config.yaml")
    summary = RunSummary(output_dir)
    records: list[dict[str, Any]] = []
    source = config.build_source()
    sinks: list[Sink] = [s.build() for s in config.stage_list("sinks")]  # type: ignore[misc]
    t_start = time.perf_counter()
    traj = TrajectoryWriter(output_dir / "trajectory.txt")
    odo_writer = TrajectoryWriter(output_dir / "trajectory_odometry.txt")
    tracked_t: list[float] = []
    tracked_T: list[np.ndarray] = []
    bar = None
    mapper: Mapper | None = None
    prefetcher: _Prefetcher | None = None
    try:
        odometry = Odometry(config)
        mapper = Mapper(Odometry(config), config.stage("backend").build(), _optional(config, "loop_closure"),  # type: ignore[union-attr, arg-type]
                        config.mapping, background=config.mapping.background, odometry_writer=odo_writer)
        odometry.relocalizer = lambda frame, feats, prepared, rec: mapper.relocalize(  # type: ignore[union-attr]
            odometry, frame, feats, prepared, rec)
        if config.mapping.revisit:
            odometry.keyframe_finder = mapper.nearest_keyframes
        for sink in sinks:
            sink.open(output_dir)
        show = config.pipeline.progress if progress is None else progress
        limit = config.pipeline.max_frames
        total = min(len(source), limit) if limit and len(source) else (limit or len(source) or None)
        if show:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)
        live = bool(getattr(source, "live", False))  # a live sensor is read on demand: it drops frames itself
        if config.pipeline.preload and not live:  # decode everything first: processing alone on the cores
            frames: Any = iter(list(itertools.islice(_timed(iter(source.frames())), limit)))
        else:
            frames = iter(source.frames()) if live else _Prefetcher(iter(source.frames()))
        prefetcher = frames if isinstance(frames, _Prefetcher) else None
        while limit is None or summary.frames < limit:
            t0 = time.perf_counter()
            frame = next(frames, None)
            wait_ms = (time.perf_counter() - t0) * 1e3
            if frame is None:
                break
            t1 = time.perf_counter()
            result = odometry.process(frame)
            rec = result.record
            rec["timings_ms"]["decode"] = frame.meta.get("decode_ms", wait_ms)
            rec["timings_ms"]["decode_wait"] = wait_ms
            mapper.on_frame(result, rec["timings_ms"])
            rec["timings_ms"]["total"] = (time.perf_counter() - t1) * 1e3
            if result.T_world_cam is not None:
                traj.write(frame.timestamp, result.T_world_cam)  # replaced by the optimized one at the end
                tracked_t.append(frame.timestamp)
                tracked_T.append(result.T_world_cam)
                summary.tracked += 1
            else:
                summary.lost += 1
            if "dropped_before" in frame.meta:  # a live source that skipped frames to keep up
                summary.dropped = int(frame.meta["dropped_before"])
            for sink in sinks:
                sink.write(frame, result.T_world_cam, rec)
            records.append(rec)
            summary.frames += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(lost=summary.lost, refresh=False)
    except KeyboardInterrupt:
        summary.interrupted = True
    except SlamkitError as exc:
        summary.error = str(exc)
        raise
    finally:
        if prefetcher is not None:
            prefetcher.close()
        if bar is not None:
            bar.close()
        traj.close()
        odo_writer.close()
        optimized: list[np.ndarray] | None = None
        if mapper is not None and mapper.anchors:
            try:
                summary.mapping = mapper.finalize(output_dir)
                optimized = [mapper.poses[k] @ T for _, k, T in mapper.anchors]
            except Exception as exc:  # the odometry trajectory is on disk already; say what failed
                summary.mapping = {"error": f"{type(exc).__name__}: {exc}"}
        for sink in sinks:
            sink.close()
        summary.wall_s = time.perf_counter() - t_start
        summary.stage_ms = _stage_stats(records)
        try:
            gt = source.ground_truth()
        except SlamkitError:
            gt = None
        source.close()
        if gt and len(tracked_t) >= 3:
            t_gt = np.array([p.timestamp for p in gt])
            T_gt = np.array([p.T_world_cam for p in gt])
            try:
                final = np.array(optimized if optimized is not None else tracked_T)
                ev = evaluate(np.array(tracked_t), final, t_gt, T_gt)
                ev["ate_odometry"] = absolute_trajectory_error(np.array(tracked_t), np.array(tracked_T), t_gt, T_gt).as_dict()
                in_map = _in_map(summary.mapping, records)
                if in_map is not None and len(in_map) == len(final) and in_map.sum() >= 3:  # a segment stayed apart
                    ev["ate_in_map"] = absolute_trajectory_error(np.array(tracked_t)[in_map], final[in_map], t_gt, T_gt).as_dict()
                summary.evaluation = ev
            except SlamkitError as exc:
                summary.evaluation = {"error": str(exc)}
        _write_stats(output_dir / "stats.json", summary, records)
    return summary


def _in_map(mapping: dict[str, Any] | None, records: list[dict[str, Any]]) -> np.ndarray | None:
    """Per tracked frame, whether its segment is in the map; None when every segment is."""
    segments = (mapping or {}).get("segments", [])
    if all(g["in_map"] for g in segments):
        return None
    inside = {g["segment"] for g in segments if g["in_map"]}
    return np.array([r.get("segment") in inside for r in records if r.get("status") == "ok"], bool)


def _optional(config: ResolvedConfig, section: str) -> Any:
    spec = config.stage(section)
    return None if spec is None else spec.build()


def _write_stats(path: Path, summary: RunSummary, records: list[dict[str, Any]]) -> None:
    doc = {
        "slamkit_version": __version__,
        "frames": summary.frames,
        "tracked": summary.tracked,
        "lost": summary.lost,
        "lost_frames": [r["index"] for r in records if r.get("status") != "ok"],
        "fallbacks": sum(1 for r in records if r.get("fallback")),
        "dropped_frames": summary.dropped,
        "wall_s": round(summary.wall_s, 3),
        "fps": round(summary.fps, 2),
        "interrupted": summary.interrupted,
        "error": summary.error,
        "stage_ms": summary.stage_ms,
        "evaluation": summary.evaluation,
        "mapping": summary.mapping,
        "per_frame": records,
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_json_default))
    tmp.replace(path)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
