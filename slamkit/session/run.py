"""A pipeline run: frames -> tracker -> mapper, with every output written as it is computed.

``Run`` takes frames from anywhere (a source read ahead in a thread, or frames pushed from a network
stream) and ``finish`` writes whatever was computed however the run ends (finished, Ctrl-C, or an error):
nothing already computed is lost.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .._version import __version__
from ..contract.config import ResolvedConfig
from ..contract.kinds import call_plugin
from ..contract.stages import Sink
from ..core.camera import CameraChoice
from ..core.errors import PluginError, SlamkitError
from ..core.evaluation import map_in_ground_truth
from ..core.logs import SAID, RunLog, in_run_context
from ..core.types import RGBDFrame, StampedPose, UnreadableFrame
from ..frontend.keyframe import KeyframeIds
from ..frontend.record import FrameRecord
from ..frontend.registrar import Preprocessed
from ..frontend.tracker import FrameResult, Tracker
from ..mapping.mapper import Mapper, MapResult
from .calibration import latency_line
from .maps import MapSession, ate_in_saved_frame
from .outputs import RunOutputs
from .result import RunResult, evaluate_run, in_map, stage_stats
from .shared import SharedMap, build_mapper

__all__ = ["Run", "RunObserver", "named_frame"]

F64 = NDArray[np.float64]
logger = logging.getLogger(__name__)


class RunObserver(Protocol):
    """Something that watches a run: told of the start, each frame, each graph update (in the mapper's thread) and
    the end. The one way to watch a run: a live view is one, and each of the pipeline's sinks is one
    (``SinkObserver``). It must not hold the run up: copy what it needs and return."""

    def on_start(self, run: Run, ground_truth: list[StampedPose] | None) -> None: ...

    def on_frame(self, run: Run, result: FrameResult) -> None: ...

    def on_graph(self, poses: dict[int, F64], edges: list[tuple[int, int, str]]) -> None: ...

    def on_finish(self, run: Run, mapped: MapResult | None) -> None: ...


class SinkObserver:
    """A sink plugin watching the run: opened at the start in the run folder, given every frame as the source gave
    it (with its pose and record), the final trajectory and keyframes where there is a map, and closed at the end.
    It writes in a thread of its own, off the tracking path, the frames handed over in order through a bounded queue:
    a sink slower than tracking holds the run up only once ``QUEUE`` frames wait, and none is dropped. An error in
    the sink names it, its method and the frame, and is raised in the run at its next frame or at the end."""

    QUEUE = 16
    _END = object()

    def __init__(self, sink: Sink[Any]) -> None:
        self.sink = sink
        self._ground_truth: list[StampedPose] | None = None
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=self.QUEUE)
        self._thread: threading.Thread | None = None
        self._failed: BaseException | None = None
        self._failed_told = False

    def on_start(self, run: Run, ground_truth: list[StampedPose] | None) -> None:
        call_plugin(self.sink, "open", run.outputs.folder)
        self._ground_truth = ground_truth
        self._thread = threading.Thread(target=in_run_context(self._write), daemon=True,
                                        name=f"slamkit-sink-{type(self.sink).__name__}")
        self._thread.start()

    def _write(self) -> None:
        while (item := self._queue.get()) is not self._END:
            if self._failed is not None:
                continue  # (the run is told; the frames still queued are not written)
            f, T, record = item
            try:
                with named_frame(f):
                    call_plugin(self.sink, "write", f, T, record)
            except BaseException as exc:  # raised in the run (with its traceback as the cause, for run.log)
                self._failed = exc

    def _raise_failure(self) -> None:
        """The sink thread's error, once (the run stops at the first raise; its end must not fail again)."""
        if self._failed is not None and not self._failed_told:
            self._failed_told = True
            raise self._failed

    def on_frame(self, run: Run, result: FrameResult) -> None:
        self._raise_failure()
        f = result.source_frame if result.source_frame is not None else result.frame
        self._queue.put((f, result.T_world_cam, result.record.to_dict()))

    def on_graph(self, poses: dict[int, F64], edges: list[tuple[int, int, str]]) -> None:
        pass

    def on_finish(self, run: Run, mapped: MapResult | None) -> None:
        try:
            if self._thread is not None:
                self._queue.put(self._END)
                self._thread.join()
            self._raise_failure()
            if mapped is not None and self._failed is None:  # (a sink that failed is only closed)
                first = run.first_stamp
                T_world_map = map_in_ground_truth(self._ground_truth or [], first) if first is not None else None
                call_plugin(self.sink, "finish", run.result.poses, mapped.keyframe_poses, T_world_map)
        finally:
            call_plugin(self.sink, "close")


@contextmanager
def named_frame(frame: RGBDFrame) -> Iterator[None]:
    """A plugin's error within names the frame (the error names the plugin and its method; the frame is the run's
    to name)."""
    try:
        yield
    except PluginError as exc:
        raise PluginError(f"frame {frame.index} (t={frame.timestamp:.6f}): {exc}") from exc


class Run:
    """One run of a configured pipeline into ``output``: ``process`` each frame in time order, then ``finish``. The
    constructor touches no file: ``open`` makes the folder ready (a folder that holds a run already is refused unless
    ``overwrite``), starts ``run.log`` and writes the resolved config; ``start`` builds the pipeline. ``log`` receives
    what a user should read at once (the camera, a guess about it, warnings). Everything the run logs, tracebacks
    included, goes to ``run.log``: the thread that opens the run is the run's until ``finish``."""

    def __init__(self, config: ResolvedConfig, output: Path, overwrite: bool = False,
                 log: Callable[[str], None] | None = None, map: MapSession | None = None,
                 inputs: Sequence[Path] = (), shared: SharedMap | None = None, label: str = "") -> None:
        self.config = config
        #: files the run reads (its recording, its config): ``overwrite`` never deletes them
        self.inputs = tuple(inputs)
        #: the map several runs track in at once (``slamkit serve --map``): its mapper and map file are the run's
        self.shared = shared
        #: the map file the run relocalizes in and (unless it localizes only) saves into
        self.map = map if shared is None else shared.map
        #: what the run maps, as its session of a map file names it (the recording, the robot)
        self.label = label
        #: the run's track of the mapper (several where runs share it)
        self.track = 0
        self._turn: AbstractContextManager[Any] = nullcontext() if shared is None else shared.turn
        self._say = log
        self._overwrite = overwrite
        self.outputs = RunOutputs(output)
        self.run_log = RunLog(self.outputs.folder)
        self.result = RunResult(Path(output))
        self.camera: CameraChoice | None = None
        self.records: list[FrameRecord] = []
        self._t_start = time.perf_counter()
        self._tracked: list[tuple[float, F64]] = []
        self.mapper: Mapper | None = None
        self.tracker: Tracker | None = None
        #: what watches the run: the pipeline's sinks, then any added (a live view) before ``start``
        self.observers: list[RunObserver] = [SinkObserver(s) for s in config.build_all("sinks", Sink)]
        self._started: list[RunObserver] = []
        self._ground_truth: list[StampedPose] | None = None

    def open(self) -> None:
        """The run folder made ready (refused where it holds a run, unless ``overwrite``), run.log started and the
        resolved config written: the first files of the run."""
        self.outputs.prepare(self._overwrite, self.inputs)
        self.run_log.open()
        try:
            self.outputs.write_config(self.config)
        except BaseException:
            self.close_log()
            raise

    @property
    def first_stamp(self) -> float | None:
        """The stamp of the first tracked frame (the map's frame is its camera's)."""
        return self._tracked[0][0] if self._tracked else None

    def start(self, ground_truth: list[StampedPose] | None = None) -> None:
        """Open the trajectories, build the tracker and the mapper (each with its own stages), and tell the
        observers (the sinks, a live view) that the run starts (with the recording's ``ground_truth``)."""
        self._ground_truth, self._t_start = ground_truth, time.perf_counter()  # (what came before is not the run's)
        self.outputs.open_trajectories()
        c = self.config
        ids = None
        if self.shared is not None:
            self.mapper, ids = self.shared.mapper, self.shared.ids
            self.track = self.shared.join(self.outputs.folder.name, self.label)
        else:
            self.mapper = build_mapper(c)
            if self.map is not None:
                self.map.join(self.track, self.label)  # (first: its map record exists if attaching fails)
                self.map.attach(self.mapper, self.mapper.registrar, c)
                ids = KeyframeIds(self.map.first_keyframe, self.map.first_segment)
        self.tracker = Tracker.from_config(c, index=self.mapper.view, ids=ids)
        self.mapper.listeners.append(self._graph_updated)
        for o in self.observers:
            o.on_start(self, ground_truth)
            self._started.append(o)

    def _graph_updated(self, mapper: Mapper) -> None:
        """In the mapper's thread, after each graph update (the map file has committed it): the observers see the
        graph."""
        if self.observers:
            poses, edges = mapper.graph.poses(), list(mapper.graph.edges)
            for o in self.observers:
                o.on_graph(poses, edges)

    def log(self, line: str) -> None:
        """A line for the user: given to the run's ``log`` (the command's console) and kept in run.log."""
        if self._say is not None:
            self._say(line)
        logger.info("%s", line, extra=SAID if self._say is not None else None)

    def note_camera(self, choice: CameraChoice | None) -> None:
        """The source's camera, once it is known: said to the user (a guess as a warning), recorded in stats.json,
        and written into config.yaml, so that the config reproduces the run."""
        if choice is None or self.camera is not None:
            return
        self.camera = choice
        self.log(choice.line())
        if choice.guessed:
            self.warn(f"the camera is a guess ({choice.origin}); give the recording a camera.yaml, or --set "
                      "source.camera=FILE (docs/guide/own-data.md)")
        self.outputs.write_config(self.config, choice.as_mapping())
        self.outputs.write_camera(choice, self.result.calibration)

    def note_calibration(self, calibration: dict[str, Any] | None, config: ResolvedConfig) -> None:
        """What was measured of the sensor before the run (``config``: the run's config with it): said, recorded in
        stats.json and config.yaml, and written with the camera as the run's run_camera.yaml (``--set
        source.camera=RUN/run_camera.yaml`` reuses it). Before ``start``."""
        self.result.calibration, self.config = calibration, config
        if calibration is not None:
            self.log(latency_line(calibration["depth_latency"]))
            self.outputs.write_config(config, None if self.camera is None else self.camera.as_mapping())
        self.outputs.write_camera(self.camera, calibration)

    def warn(self, text: str) -> None:
        """Something the user must know: said now, and kept in stats.json."""
        self.result.warnings.append(text)
        if self._say is not None:
            self._say(f"warning: {text}")
        logger.warning("%s", text, extra=SAID if self._say is not None else None)  # (said: not again on the console)

    def skip(self, frame: UnreadableFrame) -> None:
        """A frame the source could not read: recorded lost with its reason (the sinks see only frames)."""
        assert self.tracker is not None, "start() first"
        self.records.append(self.tracker.skip(frame))
        self.result.lost += 1
        self.result.frames += 1

    def preprocess(self, frame: RGBDFrame) -> Preprocessed:
        """``frame`` preprocessed for this run's tracker ahead of its turn (in the reader thread: ``process`` takes
        it as ``ahead``)."""
        assert self.tracker is not None, "start() first"
        with named_frame(frame):
            return self.tracker.registrar.preprocess_ahead(frame)

    def process(self, frame: RGBDFrame, wait_ms: float = 0.0, ahead: Preprocessed | None = None) -> FrameResult:
        """Track one frame (``wait_ms``: how long the caller waited for it; ``ahead``: the frame ``preprocess``ed
        already) and hand it to the mapper and sinks."""
        assert self.tracker is not None and self.mapper is not None, "start() first"
        mapper_failed = None
        with self._turn:  # (a map runs share: one frame at a time, so keyframes reach the mapper in id order)
            t1 = time.perf_counter()  # (the wait for the turn is another run's time)
            with named_frame(frame):
                result = self.tracker.process(frame, ahead)
            result.source_frame = frame
            rec = result.record
            rec.timings_ms["decode"] = frame.meta.get("decode_ms", wait_ms)
            rec.timings_ms["decode_wait"] = wait_ms
            if result.new_keyframe is not None and self.map is not None:
                self.map.note_frame(result.new_keyframe.kf_id, frame, self.track)  # before the mapper commits it
            try:
                self.mapper.on_frame(result, rec.timings_ms, self.track)
            except SlamkitError as exc:  # raised once this frame is kept: its pose was computed
                mapper_failed = exc
        rec.timings_ms["total"] = (time.perf_counter() - t1) * 1e3
        summary = self.result
        if result.T_world_cam is not None:
            self.outputs.tracked(frame.timestamp, result.T_world_cam)  # trajectory.txt: replaced by the optimized one
            self._tracked.append((frame.timestamp, result.T_world_cam))
            summary.tracked += 1
        else:
            summary.lost += 1
        if "dropped_before" in frame.meta:  # a live source that skipped frames to keep up
            summary.dropped = int(frame.meta["dropped_before"])
        self.records.append(rec)
        summary.frames += 1
        for o in self.observers:
            o.on_frame(self, result)
        if mapper_failed is not None:
            raise mapper_failed
        return result

    def finish(self, ground_truth: list[StampedPose] | None = None) -> RunResult:
        """Close the trajectories, optimize and write the map, evaluate against ``ground_truth`` (default: the one
        ``start`` was given) and write stats.json. A mapping failure is recorded, and the odometry trajectory stays
        on disk. The run's threads end, and so does run.log."""
        try:
            return self._finish(ground_truth if ground_truth is not None else self._ground_truth)
        finally:
            self._close_threads()
            if self.map is not None and self.shared is None:
                self.map.close()
            self.close_log()

    def _finish(self, ground_truth: list[StampedPose] | None) -> RunResult:
        self.outputs.close_trajectories()
        summary = self.result
        optimized: list[tuple[float, F64]] | None = None
        mapped: MapResult | None = None
        if self.mapper is not None and self.mapper.tracks.get(self.track):
            try:
                if self.shared is not None:  # the map goes on: this run's frames at the graph's poses now
                    mapped = self.shared.result_for(self.track)
                    self.outputs.write_trajectory("trajectory.txt", mapped.frames)
                else:
                    mapped = self.mapper.finalize()
                    self._not_written(self.outputs.write_map(mapped, self.mapper.graph), mapped.summary)
                summary.mapping, optimized = mapped.summary, mapped.frames
                if mapped.floor is not None:
                    self.log(f"floor plan: {mapped.floor.line()}")
                    if not mapped.floor.floor_seen:
                        self.warn(f"floorplan.png: {mapped.floor.description()}")
                if "error" in (mapped.summary.get("surface") or {}):
                    self.warn(f"mesh.ply not written: {mapped.summary['surface']['error']}")
            except Exception as exc:  # the odometry trajectory is on disk already; say what failed
                logger.error("mapping failed; trajectory.txt is the odometry", exc_info=True)
                summary.mapping = {"error": str(exc) if isinstance(exc, SlamkitError) else f"{type(exc).__name__}: {exc}"}
        final = optimized if optimized is not None else self._tracked
        summary.poses = [StampedPose(t, T) for t, T in final]
        summary.wall_s = time.perf_counter() - self._t_start
        summary.stage_ms = stage_stats([r.timings_ms for r in self.records])
        if ground_truth and len(self._tracked) >= 3:
            summary.evaluation = evaluate_run(self._tracked, np.array([T for _, T in final]), ground_truth,
                                              in_map(self.records, summary.mapping))
        if self.map is not None:
            self._finish_map(mapped, ground_truth, final)
        summary.stats = self._stats()
        self.outputs.write_stats(summary.stats)
        for line in summary.lines():
            logger.info("%s", line, extra=SAID)  # the command prints them itself
        self._finish_observers(mapped)  # (after stats.json: what they do at the end cannot lose it)
        return summary

    def _not_written(self, failed: dict[str, str], summary: dict[str, Any]) -> None:
        """Map outputs a full disk (or the like) kept from being written: said, and in stats.json; the rest stands."""
        for name, why in failed.items():
            self.warn(why + (" (it holds the odometry; the optimized poses are in stats.json and the evaluation)"
                             if name == "trajectory.txt" else ""))
        summary["not_written"] = sorted(failed)

    def _finish_observers(self, mapped: MapResult | None) -> None:
        """Every observer that started is told of the end, each even where one before it failed (a sink's file is
        closed); the first error is raised after."""
        failed: BaseException | None = None
        for o in self._started:
            try:
                o.on_finish(self, mapped)
            except Exception as exc:
                logger.error("%s failed at the end of the run", type(o).__name__, exc_info=True)
                failed = failed or exc
        self._started = []
        if failed is not None:
            raise failed

    def _finish_map(self, mapped: MapResult | None, ground_truth: list[StampedPose] | None,
                    final: list[tuple[float, F64]]) -> None:
        """The map file's session: closed with the final poses; which frames are localized in the map, and their ATE
        in its frame (the first session's ground-truth alignment, not aligned again)."""
        m, mapper, s = self.map, self.mapper, self.result
        assert m is not None and mapper is not None
        s.map = m.localization(self.track, mapper, self.records, mapped is not None, shared=self.shared is not None)
        ev = s.evaluation
        T_gt_map = m.ground_truth_alignment()
        if ev is not None and "ate" in ev and T_gt_map is not None and ground_truth:
            ev["ate_in_saved_frame"] = ate_in_saved_frame(final, ground_truth, T_gt_map)
        record = {"frames": s.frames, "tracked": s.tracked, "evaluation": ev, "map": s.map}
        if T_gt_map is None and ev is not None and "T_gt_est" in ev and not m.saved:
            record["T_gt_map"] = ev["T_gt_est"]  # the map's frame in the ground truth's: later sessions are scored by it
        m.finish(self.track, mapper, None if mapped is None else mapped.keyframe_poses, record)

    def _close_threads(self) -> None:
        """No thread of the run outlives it (``finish`` finalized the mapper where it had work); a map runs share
        keeps its mapper, which no longer tells this run of its updates."""
        if self.tracker is not None:
            self.tracker.close()
        if self.mapper is not None and self.shared is None:
            self.mapper.close()
        elif self.mapper is not None and self._graph_updated in self.mapper.listeners:
            self.mapper.listeners.remove(self._graph_updated)

    def close_log(self) -> None:
        """Stop writing run.log and give the folder's lock back (``finish`` does; this is for a run that never got
        there)."""
        self.run_log.close()
        self.outputs.release()

    def _stats(self) -> dict[str, Any]:
        s, records = self.result, self.records
        return {
            "slamkit_version": __version__,
            "frames": s.frames,
            "tracked": s.tracked,
            "lost": s.lost,
            "lost_frames": [r.index for r in records if r.status != "ok"],
            "fallbacks": sum(1 for r in records if r.fallback),
            "dropped_frames": s.dropped,
            "wall_s": round(s.wall_s, 3),
            "fps": round(s.fps, 2),
            "interrupted": s.interrupted,
            "error": s.error,
            "stage_ms": s.stage_ms,
            "camera": self.camera.to_record() if self.camera is not None else None,
            "warnings": s.warnings,
            "evaluation": s.evaluation,
            "mapping": s.mapping,
            **({"map": s.map} if s.map is not None else {}),
            **({"stream": s.stream} if s.stream is not None else {}),
            **({"calibration": s.calibration} if s.calibration is not None else {}),
            "per_frame": [r.to_dict() for r in records],
        }
