"""The Session: a recording and a resolved pipeline, behind every command and the Python API.

```python
recording = slamkit.open_recording("path/to/tum_folder")
result = slamkit.run(recording, overrides=["registration.type=irls"], output="runs/irls")
result.poses[0].T_world_cam, result.stats["evaluation"]["ate"]["rmse_m"]
```
"""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from ..contract.config import ResolvedConfig, load_config
from ..contract.registry import PluginCatalog
from ..contract.stages import Source
from ..core.errors import SlamkitError, SourceError
from ..core.sensor import apply_depth_model
from ..core.types import RGBDFrame, StampedPose
from ..frontend.registrar import Registrar
from .recording import Recording, open_recording
from .result import RunResult
from .run import Prefetcher, Run, timed_frames

__all__ = ["Session", "default_output_dir", "run"]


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

    def __init__(self, config: ResolvedConfig, recording: Recording | None = None) -> None:
        self.config = config
        self.recording = recording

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
        return cls(resolved, recording)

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
        """The recording's first ``limit`` frames (all: None), with the camera's depth model applied unless
        ``depth_model`` is False; the source is closed when the iteration ends."""
        source = self.source()
        try:
            for f in itertools.islice(source.frames(), limit):
                yield apply_depth_model(f) if depth_model else f
        finally:
            source.close()

    def frames_by_index(self, indices: Sequence[int], depth_model: bool = True) -> list[RGBDFrame]:
        """The recording's frames ``indices`` (in that order), with the camera's depth model applied unless
        ``depth_model`` is False; an index the recording does not have is an error."""
        wanted = set(indices)
        found: dict[int, RGBDFrame] = {}
        source = self.source()
        try:
            for f in source.frames():
                if f.index in wanted:
                    found[f.index] = apply_depth_model(f) if depth_model else f
                if len(found) == len(wanted) or f.index > max(wanted):
                    break
        finally:
            source.close()
        missing = [i for i in indices if i not in found]
        if missing:
            name = self.recording.name if self.recording is not None else "the recording"
            raise SourceError(f"{name} has no frame {missing[0]} (it has {len(source) or 'fewer'} frames)")
        return [found[i] for i in indices]

    def start(self, output: str | Path) -> Run:
        """A run into ``output`` fed by the caller, frame by frame (a network stream): ``process`` each frame,
        then ``finish``."""
        run = Run(self.config, Path(output))
        run.start()
        return run

    def run(self, output: str | Path | None = None, progress: bool | None = None) -> RunResult:
        """Run the pipeline over the recording into ``output`` (default ``runs/<time>``); the outputs are on disk
        however the run ends (an error is raised after they are written)."""
        out = Path(output) if output is not None else default_output_dir()
        run = Run(self.config, out)
        source = self.source()
        prefetcher: Prefetcher | None = None
        bar = None
        try:
            run.start()
            show = self.config.pipeline.progress if progress is None else progress
            limit = self.config.pipeline.max_frames
            bar = _progress(source, limit) if show else None
            frames, prefetcher = self._frames(source, limit)
            while limit is None or run.result.frames < limit:
                t0 = time.perf_counter()
                frame = next(frames, None)
                if frame is None:
                    break
                run.process(frame, (time.perf_counter() - t0) * 1e3)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(lost=run.result.lost, refresh=False)
        except KeyboardInterrupt:
            run.result.interrupted = True
        except SlamkitError as exc:
            run.result.error = str(exc)
            raise
        finally:
            if prefetcher is not None:
                prefetcher.close()
            if bar is not None:
                bar.close()
            self._finish(run, source)
        return run.result

    def _frames(self, source: Source[Any], limit: int | None) -> tuple[Iterator[RGBDFrame], Prefetcher | None]:
        """The source's frames: read on demand from a live sensor (it drops frames itself), decoded up front with
        ``pipeline.preload`` (processing alone on the cores), else decoded ahead in a reader thread."""
        if source.live:
            return iter(source.frames()), None
        if self.config.pipeline.preload:
            return iter(list(itertools.islice(timed_frames(iter(source.frames())), limit))), None
        prefetcher = Prefetcher(iter(source.frames()))
        return prefetcher, prefetcher

    @staticmethod
    def _finish(run: Run, source: Source[Any]) -> None:
        gt: list[StampedPose] | None
        try:
            gt = source.ground_truth()
        except SlamkitError:
            gt = None
        try:
            run.finish(gt)
        finally:
            source.close()


def _progress(source: Source[Any], limit: int | None) -> Any:
    from tqdm import tqdm

    n = len(source)
    total = min(n, limit) if limit and n else (limit or n or None)
    return tqdm(total=total, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)


def run(
    recording: Recording | str | Path | None = None, *, config: str | Path | None = None, overrides: Sequence[str] = (),
    output: str | Path | None = None, progress: bool = False, plugins: Iterable[Any] = (),
) -> RunResult:
    """Run a pipeline on a recording (default: the built-in sample) and return its poses and stats.

    ``config``: a pipeline YAML (the packaged defaults fill what it omits); ``overrides``: ``KEY=VALUE`` settings
    as ``--set`` takes them; ``output``: the run folder (default ``runs/<time>``)."""
    rec = recording if recording is not None or config is not None else open_recording()
    return Session.open(rec, config=config, overrides=overrides, plugins=plugins).run(output, progress=progress)
