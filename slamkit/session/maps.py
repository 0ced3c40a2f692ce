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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..core.errors import MapError, SlamkitError
from ..core.evaluation import ate_in_frame
from ..core.types import RGBDFrame, StampedPose
from ..frontend.keyframe import Keyframe
from ..frontend.record import FrameRecord
from ..frontend.registrar import Registrar
from ..io.mapfile import MapFile, SavedEdge
from ..mapping.landmarks import LandmarkChanges
from ..mapping.mapper import Mapper

__all__ = ["MapSession", "Measurement", "ate_in_saved_frame", "load_keyframes"]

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


@dataclass
class _Member:
    """A run's session in the file (one per run; several where robots share the map)."""

    source: str
    session_id: int | None = None
    written_frames: int = 0  # of the run's track (the mapper's anchors of it)
    committed: int = 0  # keyframes


class MapSession:
    """A map file ``path`` that runs track in: a new file where there is none, else the saved map. Each run that
    joins (``join``, one track of the mapper) is a session of its own in the file; ``localize``: the file is only
    read, and nothing of the runs is saved into it; ``shared``: robots share it (their runs end while it goes on)."""

    def __init__(self, path: str | Path, localize: bool = False, shared: bool = False) -> None:
        self.path, self.localize, self.shared = Path(path), localize, shared
        t0 = time.perf_counter()
        if not self.path.exists():
            if localize:
                raise MapError(f"{self.path}: no such map file; --localize needs a saved map (make one with "
                               f"`slamkit run REC --map {self.path}`)")
            self.file = MapFile.create(self.path)
        else:
            self.file = MapFile.open(self.path, readonly=localize)
        #: the saved map's keyframes are 0 .. first_keyframe - 1; the runs' segments are numbered from first_segment
        self.first_keyframe = 0
        self.first_segment = 0
        self.timings_s: dict[str, float] = {"open": time.perf_counter() - t0}
        self._config_yaml = ""
        self._members: dict[int, _Member] = {}
        self._frames: dict[int, tuple[int, RGBDFrame]] = {}  # new keyframe -> (its track, the source's frame)
        self._session_of: dict[int, int] = {}  # keyframe -> the session it was committed in
        self._lock = threading.Lock()
        self._written_keyframes = 0
        self._written_edges = 0

    @property
    def saved(self) -> bool:
        return self.first_keyframe > 0

    # -- before the first frame ----------------------------------------------------------------------------
    def attach(self, mapper: Mapper, registrar: Registrar, config: ResolvedConfig) -> None:
        """The saved keyframes into ``mapper`` (each frame observed again by ``registrar``: the depth model, the
        preprocessors and the registration's preparation of the run's pipeline), and, unless localizing, the file's
        writer onto the mapper's updates (first of its listeners: what the others see is saved)."""
        t0 = time.perf_counter()
        keyframes, edges = load_keyframes(self.file, registrar)
        if mapper.adjustment is not None:  # (before the preload: landmarks made from the saved keyframes are new)
            mapper.adjustment.landmarks.keep_changes = not self.localize
        if keyframes:
            try:
                mapper.preload(keyframes, edges, hold=self.localize,
                               landmarks=self.file.landmarks() if mapper.adjustment is not None else None)
            except ValueError as exc:
                raise MapError(f"{self.path}: its landmarks are damaged ({exc})") from None
        self.first_keyframe = len(keyframes)
        self.first_segment = max((kf.segment for kf in keyframes), default=-1) + 1
        self._written_keyframes, self._written_edges = len(keyframes), len(mapper.graph.measurements)
        self.timings_s["load"] = time.perf_counter() - t0
        if keyframes:
            logger.info("map %s: %d keyframes of %d session(s) loaded in %.2f s", self.path, len(keyframes),
                        len(self.file.sessions()), self.timings_s["open"] + self.timings_s["load"])
        if not self.localize:
            self._config_yaml = yaml.safe_dump(config.to_dict(), sort_keys=False)
            mapper.listeners.insert(0, self.commit)

    def join(self, track: int, source: str) -> None:
        """A run (the mapper's ``track``) of ``source`` is a session of the file from its first keyframe on."""
        with self._lock:
            self._members[track] = _Member(source)

    def committed(self, track: int) -> int:
        """The keyframes the run of ``track`` committed to the file."""
        return self._members[track].committed

    # -- as the runs go ----------------------------------------------------------------------------------------
    def note_frame(self, kf_id: int, frame: RGBDFrame, track: int = 0) -> None:
        """The frame of the new keyframe ``kf_id`` of ``track`` as the source gave it (the file keeps the sensor's
        images)."""
        if not self.localize:
            with self._lock:
                self._frames[kf_id] = (track, frame)

    def commit(self, mapper: Mapper) -> None:
        """In the mapper's thread, after a graph update: the new keyframes (each in its run's session), the new
        edges and every keyframe's pose, and the frames tracked so far, in one transaction."""
        records = mapper.store.records[self._written_keyframes:]
        measurements = mapper.graph.measurements[self._written_edges:]
        if not records and not measurements:
            return
        with self._lock:  # (runs join, and note their keyframes' frames, from their own threads)
            noted = [self._frames.pop(r.kf.kf_id) for r in records]
            members = list(self._members.items())
        rows = []
        for r, (track, frame) in zip(records, noted):
            session = self._session(track, frame)
            self._session_of[r.kf.kf_id] = session
            rows.append((session, r.kf.kf_id, frame, mapper.graph.group_of(r.kf.kf_id), r.kf.T_world_kf,
                         r.kf.frame.velocity, r.kf.features))
            self._members[track].committed += 1
        edges = [(self._session_of_edge(mapper, members, a, b), SavedEdge(a, b, kind, T, info))
                 for a, b, T, info, kind in measurements]
        n_kf = self._written_keyframes + len(records)
        frames = []
        for track, member in members:
            if member.session_id is None:
                continue
            anchors = mapper.tracks.get(track, [])[member.written_frames:]  # (the tracker's thread appends: a copy)
            # up to the first frame whose keyframe is not in the file yet (the rest come next time)
            ready = anchors[:next((i for i, a in enumerate(anchors) if a[1] >= n_kf), len(anchors))]
            frames += [(member.session_id, *a) for a in ready]
            member.written_frames += len(ready)
        self.file.add(rows, edges, mapper.graph.poses(), frames, _landmark_changes(mapper))
        self._written_keyframes = n_kf
        self._written_edges += len(measurements)

    def _session(self, track: int, frame: RGBDFrame) -> int:
        """The session of ``track``'s run, begun at its first keyframe (with that frame's camera)."""
        member = self._members[track]
        if member.session_id is None:
            member.session_id = self.file.begin_session(member.source, frame.camera, self._config_yaml)
        return member.session_id

    def _session_of_edge(self, mapper: Mapper, members: list[tuple[int, _Member]], a: int, b: int) -> int:
        """An edge is its newer keyframe's session's; one between saved keyframes (a return between them) goes to the
        first session begun (begun now, for the first run that joined, where none has been)."""
        newer = max(a, b)
        if newer in self._session_of:
            return self._session_of[newer]
        begun = [m.session_id for _, m in members if m.session_id is not None]
        if begun:
            return begun[0]
        track = members[0][0]
        return self._session(track, mapper.store.records[newer].kf.frame)

    # -- the end ---------------------------------------------------------------------------------------------
    def finish(self, track: int, mapper: Mapper, poses: dict[int, F64] | None, summary: dict[str, Any]) -> None:
        """The run of ``track`` ends: every keyframe's pose (and the segments' groups) as ``poses`` has them, the
        frames it tracked since its last commit, what changed in the landmarks (a run's own map: its mapper has
        finished; a shared map's landmarks are its mapper thread's to write, and ``settle``'s) and its summary.
        Without ``poses`` (the mapping failed) the file keeps what was committed."""
        member = self._members.get(track)
        if self.localize or member is None or member.session_id is None or poses is None:
            return
        groups = {k: mapper.graph.group_of(k) for k in poses}
        self.file.finish_session(member.session_id, summary, poses, groups,
                                 mapper.tracks.get(track, [])[member.written_frames:],
                                 None if self.shared else _landmark_changes(mapper))

    def settle(self, mapper: Mapper, poses: dict[int, F64]) -> None:
        """The final poses of a map that several runs shared, once every run has ended."""
        if not self.localize and len(mapper.store) > self.first_keyframe:
            self.file.settle(poses, {k: mapper.graph.group_of(k) for k in poses}, _landmark_changes(mapper))

    def ground_truth_alignment(self) -> F64 | None:
        """``T_gt_map``: the map's frame in the ground truth's, from the alignment of the session that made the map
        (None where it had no ground truth)."""
        for s in self.file.sessions():
            if s.summary and s.summary.get("T_gt_map") is not None:
                return np.array(s.summary["T_gt_map"], np.float64)
        return None

    def close(self) -> None:
        self.file.close()

    def localization(self, track: int, mapper: Mapper, records: list[FrameRecord], mapped: bool,
                     shared: bool = False) -> dict[str, Any]:
        """A run's ``map`` record in stats.json: the file, the saved and the new keyframes, the time to open it, and,
        in a saved or shared map, the frames localized in it (their keyframes joined to the map's first) and those
        not (none where the mapping did not end with a map)."""
        out: dict[str, Any] = {
            "file": str(self.path), "localize": self.localize, "saved_keyframes": self.first_keyframe,
            "new_keyframes": sum(r.new_keyframe_id is not None for r in records) if self.localize else
            self.committed(track), "open_s": round(self.timings_s["open"], 3),
            "load_s": round(self.timings_s.get("load", 0.0), 3)}
        if self.saved or shared:
            first = mapper.graph.group_of(0)
            inside = {r.index for r in records if mapped and r.status == "ok" and r.keyframe is not None
                      and mapper.graph.group_of(r.keyframe) == first}
            out.update(localized=len(inside), not_localized=sorted({r.index for r in records} - inside))
        return out


def _landmark_changes(mapper: Mapper) -> LandmarkChanges | None:
    return None if mapper.adjustment is None else mapper.adjustment.landmarks.changes()


def ate_in_saved_frame(final: list[tuple[float, F64]], ground_truth: list[StampedPose], T_gt_map: F64) -> dict[str, Any]:
    """The ATE of a session's poses in a saved map's frame, placed by the alignment of the session that made the map
    (``T_gt_map``), not aligned again."""
    try:
        return ate_in_frame(np.array([t for t, _ in final]), np.array([T for _, T in final]),
                            np.array([p.timestamp for p in ground_truth]),
                            np.array([p.T_world_cam for p in ground_truth]), T_gt_map).as_dict()
    except SlamkitError as exc:
        return {"error": str(exc)}
