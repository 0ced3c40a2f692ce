"""The Session: a recording and a resolved pipeline, behind every command and the Python API.

```python
recording = slamkit.open_recording("path/to/tum_folder")
result = slamkit.run(recording, overrides=["registration.type=irls"], output="runs/irls")
result.poses[0].T_world_cam, result.stats["evaluation"]["ate"]["rmse_m"]
```
"""

from __future__ import annotations

import itertools
import logging
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from ..contract.config import ResolvedConfig, load_config
from ..contract.kinds import call_plugin
from ..contract.registry import PluginCatalog
from ..contract.stages import Source
from ..core.errors import ConfigError, PluginError, RunWarning, SlamkitError, SourceError
from ..core.logs import SAID
from ..core.sensor import apply_depth_model
from ..core.types import RGBDFrame, StampedPose, UnreadableFrame, readable
from ..frontend.registrar import Registrar
from .calibration import with_estimated_latency
from .maps import MapSession
from .reader import Playback, Prefetcher, ReadFrame, timed_frames
from .recording import Recording, open_recording
from .result import RunResult
from .run import Run, RunObserver

__all__ = ["TERMINATING", "Session", "default_output_dir", "finishing", "run", "single_threaded_blas"]

#: the signals that end a command as Ctrl-C does (a dropped SSH session sends SIGHUP)
TERMINATING = (signal.SIGTERM, signal.SIGHUP)

logger = logging.getLogger(__name__)


def default_output_dir(root: Path = Path("runs")) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = root / stamp
    n = 1
    while out.exists():
        n += 1
        out = root / f"{stamp}-{n}"
    return out


class Session:
    """A pipeline configuration resolved for one recording (``config``: defaults <- a YAML file <- overrides,
    with the recording's source), and what can be done with it: run it, read its frames, register its frames."""

    def __init__(self, config: ResolvedConfig, recording: Recording | None = None,
                 config_file: Path | None = None) -> None:
        self.config = config
        self.recording = recording
        self.config_file = config_file

    @classmethod
    def open(
        cls, recording: Recording | str | Path | None = None, *, config: str | Path | None = None,
        overrides: Sequence[str] = (), catalog: PluginCatalog | None = None, plugins: Iterable[Any] = (),
    ) -> Session:
        """Resolve the pipeline for ``recording`` (a ``Recording``, a path, or None for the configuration's own
        source). ``plugins``: plugin modules to add to the installed ones (tests, notebooks)."""
        catalog = catalog or PluginCatalog(extra_plugins=plugins)
        if recording is not None and not isinstance(recording, Recording):
            recording = open_recording(recording, catalog=catalog)
        opening = recording.overrides() if recording is not None else []
        resolved = load_config(Path(config) if config is not None else None, [*opening, *overrides], catalog)
        return cls(resolved, recording, Path(config) if config is not None else None)

    @property
    def source_name(self) -> str:
        spec = self.config.stage("source")
        assert spec is not None
        return spec.info.name

    def source(self) -> Source[Any]:
        """A new instance of the recording's source (close it when done)."""
        return self.config.build_source()

    def registrar(self) -> Registrar:
        """A registrar with this pipeline's stages (its own plugin instances)."""
        return Registrar.from_config(self.config)

    def frames(self, limit: int | None = None, depth_model: bool = True) -> Iterator[RGBDFrame]:
        """The recording's first ``limit`` readable frames (all: None), with the camera's depth model applied unless
        ``depth_model`` is False; the source is closed when the iteration ends."""
        source = self.source()
        try:
            for f in itertools.islice(readable(source.frames()), limit):
                yield apply_depth_model(f) if depth_model else f
        finally:
            source.close()

    def frames_by_index(self, indices: Sequence[int], depth_model: bool = True) -> list[RGBDFrame]:
        """The recording's frames ``indices`` (in that order), with the camera's depth model applied unless
        ``depth_model`` is False; an index the recording does not have, or cannot read, is an error."""
        wanted = set(indices)
        found: dict[int, RGBDFrame] = {}
        source = self.source()
        try:
            for f in source.frames():
                if f.index in wanted:
                    if isinstance(f, UnreadableFrame):
                        raise SourceError(f"frame {f.index} cannot be read: {f.reason}")
                    found[f.index] = apply_depth_model(f) if depth_model else f
                if len(found) == len(wanted) or f.index > max(wanted):
                    break
        finally:
            source.close()
        missing = [i for i in indices if i not in found]
        if missing:
            raise SourceError(f"{self._name} has no frame {missing[0]} (it has {len(source) or 'fewer'} frames)")
        return [found[i] for i in indices]

    @property
    def _name(self) -> str:
        return self.recording.name if self.recording is not None else "the recording"

    def start(self, output: str | Path, overwrite: bool = False) -> Run:
        """A run into ``output`` fed by the caller, frame by frame (a network stream): ``process`` each frame,
        then ``finish`` (scored against the recording's ground truth, where it has one)."""
        gt = None
        if self.recording is not None:  # (a recording's, never a live device's: it is not opened here)
            source = self.source()
            try:
                gt = self._ground_truth_for_view(source)
            finally:
                source.close()
        run = Run(self.config, Path(output), overwrite)
        run.open()
        run.start(gt)
        return run

    def run(self, output: str | Path | None = None, progress: bool | None = None, overwrite: bool = False,
            log: Callable[[str], None] | None = None, observers: Sequence[RunObserver] = (),
            map: str | Path | None = None, localize: bool = False) -> RunResult:
        """Run the pipeline over the recording into ``output`` (default ``runs/<time>``); the outputs are on disk
        however the run ends (an error is raised after they are written). ``overwrite`` replaces a run already in
        ``output``; ``log`` receives the lines a user should read at once (the camera, warnings); ``observers``
        watch the run (a live view). ``map``: a map file to map into (a new one where there is none) or to add a
        session to; with ``localize`` the run is localized in it and the file is left as it was."""
        if localize and map is None:
            raise ConfigError("localize needs a map file to localize in (--map FILE)")
        with single_threaded_blas():
            return self._run(Path(output) if output is not None else default_output_dir(), progress, overwrite, log,
                             observers, map, localize)

    def _run(self, out: Path, progress: bool | None, overwrite: bool, log: Callable[[str], None] | None,
             observers: Sequence[RunObserver], map_path: str | Path | None, localize: bool) -> RunResult:
        run = Run(self.config, out, overwrite, log, inputs=self._inputs())
        source = self.source()  # first: a device that is not there (or a recording that cannot be read) writes nothing
        try:
            run.open()
        except BaseException:
            source.close()
            raise
        run.observers.extend(observers)
        try:
            config, source, calibration = with_estimated_latency(self.config, source, run.log)
            if map_path is not None:
                rec = self.recording
                label = str(rec.path.resolve()) if rec is not None and rec.path is not None else self.source_name
                run.map, run.label = MapSession(map_path, localize), label
            run.note_camera(source.camera_choice)  # (a view shows it from the start)
            run.note_calibration(calibration, config)
            run.start(self._ground_truth_for_view(source))
            self._feed(run, source, config.pipeline.progress if progress is None else progress)
        except KeyboardInterrupt:
            run.result.interrupted = True
            logger.warning("interrupted: the outputs are written with what was computed")
        except SlamkitError as exc:
            run.result.error = str(exc)
            logger.error("%s", exc, exc_info=True, extra=SAID)  # the command says it; the traceback is for run.log
            raise
        except Exception as exc:
            run.result.error = f"{type(exc).__name__}: {exc}"
            logger.exception("the run failed (a bug in slamkit or a plugin: please report it with this log)")
            raise
        finally:
            try:
                with finishing():
                    self._finish(run, source)
            finally:
                run.close_log()
        if run.result.frames == 0 and not run.result.interrupted:
            raise SourceError(f"{self._name}: no frame to process (an empty recording, or its images were not found; "
                              "for an MCAP file, name its topics with source.color_topic and source.depth_topic)")
        return run.result

    def _inputs(self) -> list[Path]:
        """The files the run reads (the recording, where it is a file or a folder, and the config file)."""
        rec = self.recording.path if self.recording is not None else None
        return [p for p in (rec, self.config_file) if p is not None]

    @staticmethod
    def _ground_truth_for_view(source: Source[Any]) -> list[StampedPose] | None:
        """The recording's ground truth for the observers (a view draws it); one that cannot be read is said at the
        end of the run."""
        try:
            gt: list[StampedPose] | None = source.ground_truth()
        except SlamkitError:
            gt = None
        return gt

    def _feed(self, run: Run, source: Source[Any], show: bool) -> None:
        """Every frame of the source into the run, read and preprocessed ahead in a thread (a live sensor: on demand;
        with ``pipeline.preload``: all decoded first, so that processing has the cores alone)."""
        limit = self.config.pipeline.max_frames
        prefetcher: Prefetcher | Playback | None = None
        frames: Iterator[ReadFrame]
        if source.live:
            frames = ((f, None) for f in source_frames(source))
        elif self.config.pipeline.preload:
            frames = iter([(f, None) for f in itertools.islice(timed_frames(source_frames(source)), limit)])
        elif self.config.pipeline.playback_rate is not None:
            frames = prefetcher = Playback(source_frames(source), self.config.pipeline.playback_rate)
        else:
            frames = prefetcher = Prefetcher(source_frames(source), ahead=run.preprocess)
        bar = _progress(source, limit) if show else None
        try:
            while limit is None or run.result.frames < limit:
                t0 = time.perf_counter()
                frame, ahead = next(frames, (None, None))
                if frame is None:
                    break
                if isinstance(frame, UnreadableFrame):
                    run.skip(frame)
                else:
                    run.process(frame, (time.perf_counter() - t0) * 1e3, ahead)
                    run.note_camera(source.camera_choice)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(lost=run.result.lost, refresh=False)
        finally:
            if prefetcher is not None:
                prefetcher.close()
            if bar is not None:
                bar.close()

    def _finish(self, run: Run, source: Source[Any]) -> None:
        gt: list[StampedPose] | None = None
        try:
            gt = source.ground_truth()
        except SlamkitError as exc:  # the run is scored without it, and says why
            run.warn(f"no ATE: the ground truth cannot be read ({exc})")
            run.result.evaluation = {"error": f"ground truth: {exc}"}
        for text in source.warnings:
            run.warn(text)
        try:
            run.finish(gt)
        finally:
            source.close()


def source_frames(source: Source[Any]) -> Iterator[RGBDFrame | UnreadableFrame]:
    """The source's frames; an unexpected exception in the source is a PluginError that names it and the frame
    it stopped after."""
    last: int | None = None
    try:
        for frame in call_plugin(source, "frames"):
            last = frame.index
            yield frame
    except SlamkitError:
        raise
    except Exception as exc:
        where = f"after frame {last}" if last is not None else "before its first frame"
        raise PluginError(f"source plugin {type(source).name!r} raised in frames() {where}: "
                          f"{type(exc).__name__}: {exc}") from exc


@contextmanager
def finishing() -> Iterator[None]:
    """While the outputs are written, Ctrl-C, SIGTERM and SIGHUP wait: a second signal would leave them half
    written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    said: list[int] = []

    def wait(signum: int, _frame: Any) -> None:
        if not said:
            print("slamkit: finishing: the outputs are being written", file=sys.stderr)
            said.append(signum)

    saved = {sig: signal.signal(sig, wait) for sig in (signal.SIGINT, *TERMINATING)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _progress(source: Source[Any], limit: int | None) -> Any:
    from tqdm import tqdm

    n = len(source)
    total = min(n, limit) if limit and n else (limit or n or None)
    return tqdm(total=total, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)


def single_threaded_blas() -> Any:
    """A context in which numpy's (and OpenCV's) BLAS use one thread: the pipeline's matrices are small and its own
    threads (reader, tracker, mapper) already keep the cores busy, and BLAS threads that spin between calls take
    the tracker's core (benchmarks/pipeline.py on two cores: several milliseconds per frame)."""
    return threadpool_limits(limits=1, user_api="blas")


def run(
    recording: Recording | str | Path | None = None, *, config: str | Path | None = None, overrides: Sequence[str] = (),
    output: str | Path | None = None, progress: bool = False, plugins: Iterable[Any] = (),
    map: str | Path | None = None, localize: bool = False,
) -> RunResult:
    """Run a pipeline on a recording (default: the built-in sample) and return its poses and stats.

    ``config``: a pipeline YAML (the packaged defaults fill what it omits); ``overrides``: ``KEY=VALUE`` settings
    as ``--set`` takes them; ``output``: the run folder (default ``runs/<time>``); ``map``: a map file to map into
    or to add a session to (``localize``: only localize in it, the file unchanged)."""
    rec = recording if recording is not None or config is not None else open_recording()
    session = Session.open(rec, config=config, overrides=overrides, plugins=plugins)
    result = session.run(output, progress=progress, map=map, localize=localize)
    told = [*result.warnings, *([] if output is not None else [f"no output= given: the run was written to "
                                                                 f"{result.output_dir}"])]
    for text in told:  # (the command line prints them; a script sees them as Python warnings)
        warnings.warn(text, RunWarning, stacklevel=2)
    return result
