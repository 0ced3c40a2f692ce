"""A run in a map file: the saved keyframes loaded into the mapper before the first frame (so that the tracker
relocalizes in them and the loop closures link to them), and, unless the run only localizes, the new keyframes,
their edges and every keyframe's pose committed to the file as the mapper adds them.

```python
result = slamkit.run("rec_a", output="runs/a", map="desk.map")                    # map, saved into desk.map
result = slamkit.run("rec_b", output="runs/b", map="desk.map", localize=True)     # localize, desk.map untouched
slamkit.Map.open("desk.map").info().lines()
```
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..core.errors import MapError
from ..core.types import RGBDFrame
from ..frontend.keyframe import Keyframe
from ..frontend.registrar import Registrar
from ..io.mapfile import MapFile, SavedEdge
from ..mapping.mapper import Mapper, MapResult

__all__ = ["MapSession", "Measurement", "load_keyframes"]

F64 = NDArray[np.float64]
logger = logging.getLogger(__name__)


Measurement = tuple[int, int, F64, F64, str]


def load_keyframes(file: MapFile, registrar: Registrar, id_offset: int = 0,
                   segment_offset: int = 0) -> tuple[list[Keyframe], list[Measurement]]:
    """A map file's keyframes, each frame observed again by ``registrar`` (the depth model, the preprocessors and the
    registration's preparation of its pipeline), and its edges (a, b, T_a_b, information, kind); ids and segments
    shifted by the offsets (a map loaded after another)."""
    cameras = {s.id: s.camera for s in file.sessions()}
    keyframes: list[Keyframe] = []
    for saved in file.keyframes():
        if saved.kf_id != len(keyframes):
            raise MapError(f"{file.path}: keyframe ids are not consecutive ({saved.kf_id} after {len(keyframes) - 1}); "
                           "the file was not written by slamkit")
        obs = registrar.observe(saved.frame(cameras[saved.session]), saved.velocity, features=False)
        keyframes.append(Keyframe(saved.kf_id + id_offset, obs.frame, saved.features, obs.prepared, saved.T_map_kf,
                                  segment=saved.segment + segment_offset))
    edges = [(e.a + id_offset, e.b + id_offset, e.T_a_b, e.information, e.kind) for e in file.edges()]
    return keyframes, edges


class MapSession:
    """One run's session of a map file ``path``: a new file where there is none, else a new session in the saved
    map (``localize``: the file is only read, and nothing of the run is saved into it)."""

    def __init__(self, path: str | Path, localize: bool = False, source: str = "") -> None:
        self.path, self.localize, self.source = Path(path), localize, source
        t0 = time.perf_counter()
        if not self.path.exists():
            if localize:
                raise MapError(f"{self.path}: no such map file; --localize needs a saved map (make one with "
                               f"`slamkit run REC --map {self.path}`)")
            self.file = MapFile.create(self.path)
        else:
            self.file = MapFile.open(self.path, readonly=localize)
        self.session_id: int | None = None
        #: the saved map's keyframes are 0 .. first_keyframe - 1; the run's segments are numbered from first_segment
        self.first_keyframe = 0
        self.first_segment = 0
        self.timings_s: dict[str, float] = {"open": time.perf_counter() - t0}
        self.committed = 0
        self._config_yaml = ""
        self._frames: dict[int, RGBDFrame] = {}
        self._lock = threading.Lock()
        self._written_keyframes = 0
        self._written_edges = 0
        self._written_frames = 0

    @property
    def saved(self) -> bool:
        return self.first_keyframe > 0

    # -- before the first frame ----------------------------------------------------------------------------
    def attach(self, mapper: Mapper, registrar: Registrar, config: ResolvedConfig) -> None:
        """The saved keyframes into ``mapper`` (each frame observed again by ``registrar``: the depth model, the
        preprocessors and the registration's preparation of the run's pipeline), and, unless localizing, the file's
        writer onto the mapper's updates."""
        t0 = time.perf_counter()
        keyframes, edges = load_keyframes(self.file, registrar)
        if keyframes:
            mapper.preload(keyframes, edges, hold=self.localize)
        self.first_keyframe = len(keyframes)
        self.first_segment = max((kf.segment for kf in keyframes), default=-1) + 1
        self._written_keyframes, self._written_edges = len(keyframes), len(mapper.graph.measurements)
        self.timings_s["load"] = time.perf_counter() - t0
        if keyframes:
            logger.info("map %s: %d keyframes of %d session(s) loaded in %.2f s", self.path, len(keyframes),
                        len(self.file.sessions()), self.timings_s["open"] + self.timings_s["load"])
        if not self.localize:
            self._config_yaml = yaml.safe_dump(config.to_dict(), sort_keys=False)

    # -- as the run goes -------------------------------------------------------------------------------------
    def note_frame(self, kf_id: int, frame: RGBDFrame) -> None:
        """The frame of the new keyframe ``kf_id`` as the source gave it (the file keeps the sensor's images)."""
        if not self.localize:
            with self._lock:
                self._frames[kf_id] = frame

    def commit(self, mapper: Mapper) -> None:
        """In the mapper's thread, after a graph update: the new keyframes, the new edges and every keyframe's pose,
        in one transaction (nothing where the session only localizes)."""
        if self.localize:
            return
        records = mapper.store.records[self._written_keyframes:]
        measurements = mapper.graph.measurements[self._written_edges:]
        if not records and not measurements:
            return
        with self._lock:
            images = [self._frames.pop(r.kf.kf_id) for r in records]
        if self.session_id is None:
            camera = images[0].camera if images else mapper.store.records[-1].kf.frame.camera
            self.session_id = self.file.begin_session(self.source, camera, self._config_yaml)
        rows = [(r.kf.kf_id, frame, mapper.graph.group_of(r.kf.kf_id), r.kf.T_world_kf, r.kf.frame.velocity,
                 r.kf.features) for r, frame in zip(records, images)]
        poses = mapper.graph.poses()
        n_kf = self._written_keyframes + len(records)
        anchors = mapper.anchors[self._written_frames:]  # (the tracker's thread appends; a slice is a copy)
        # the frames tracked so far up to the first whose keyframe is not in the file yet (the rest come next time)
        frames = anchors[:next((i for i, a in enumerate(anchors) if a[1] >= n_kf), len(anchors))]
        self.file.add(self.session_id, rows, [SavedEdge(a, b, kind, T, info) for a, b, T, info, kind in measurements],
                      poses, frames)
        self._written_keyframes = n_kf
        self._written_edges += len(measurements)
        self._written_frames += len(frames)
        self.committed += len(records)

    # -- the end ---------------------------------------------------------------------------------------------
    def finish(self, mapper: Mapper | None, mapped: MapResult | None, summary: dict[str, Any]) -> None:
        """The final poses (and the segments' final groups) of every keyframe and the session's summary; the file is
        closed. Without a final map (the mapping failed) the file keeps what was committed."""
        try:
            if not self.localize and self.session_id is not None and mapped is not None and mapper is not None:
                groups = {k: mapper.graph.group_of(k) for k in mapped.keyframe_poses}
                self.file.finish_session(self.session_id, summary, mapped.keyframe_poses, groups,
                                         mapper.anchors[self._written_frames:])
        finally:
            self.file.close()

    def ground_truth_alignment(self) -> F64 | None:
        """``T_gt_map``: the map's frame in the ground truth's, from the alignment of the session that made the map
        (None where it had no ground truth)."""
        for s in self.file.sessions():
            if s.summary and s.summary.get("T_gt_map") is not None:
                return np.array(s.summary["T_gt_map"], np.float64)
        return None

    def close(self) -> None:
        self.file.close()

    def in_map(self, mapper: Mapper, kf_id: int) -> bool:
        """Whether keyframe ``kf_id`` is in the saved map's group (its frames are localized in the map)."""
        return self.saved and mapper.graph.group_of(kf_id) == mapper.graph.group_of(0)
