"""One map that several runs track in at once: the robots of ``slamkit serve --map FILE``.

The map's mapper (its keyframe store, place index and pose graph, with their worker thread), its map file and the
sequence of its keyframe and segment ids belong to the ``SharedMap``; each robot's ``Run`` has a tracker of its own
(its registrar, its motion model, its current keyframe) and joins as one track of the mapper and one session of the
file. Frames take turns: a robot's frame is tracked and handed to the mapper while it holds ``turn``, so keyframe
ids reach the mapper in the order they were given and the mapper sees one stream of keyframes, whichever robot made
them. A robot relocalizes in every keyframe of the map, its own and the other robots' (saved or made live), and its
poses are in the map's frame once it has.

A robot's run ends with its trajectory at the graph's poses of that moment (its folder's ``trajectory.txt``); the
map's own outputs (``map.ply``, ``mesh.ply``, ``keyframes.g2o``, the floor plan, and every robot's trajectory at the
final poses) are written into the map's folder when the server stops, and the file gets the final poses.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..contract.stages import Backend, BundleAdjuster, PlaceRecognizer, SurfaceFusion
from ..frontend.keyframe import KeyframeIds
from ..frontend.registrar import Registrar
from ..mapping.mapper import Mapper, MapResult
from ..mapping.voxel_map import VoxelMap
from .maps import MapSession
from .outputs import RunOutputs

__all__ = ["SharedMap", "build_mapper"]

F64 = NDArray[np.float64]


def build_mapper(config: ResolvedConfig) -> Mapper:
    """A mapper with its own stages (registrar, backend, place recognizer, bundle adjuster, surface)."""
    backend = config.build("backend", Backend)
    assert backend is not None  # a required kind
    return Mapper(Registrar.from_config(config), backend, config.build("loop_closure", PlaceRecognizer),
                  config.mapping, config.build("bundle_adjustment", BundleAdjuster), config.build("surface", SurfaceFusion))


class SharedMap:
    """The map file ``path`` (a new one where there is none; ``localize``: only read) that the runs that join track
    in, with the map's outputs written into ``output`` at ``close``."""

    def __init__(self, config: ResolvedConfig, path: str | Path, output: Path, localize: bool = False) -> None:
        self.config = config
        self.outputs = RunOutputs(output)
        self.outputs.prepare()  # locked now: a robot of the same name takes another folder
        try:
            self.map = MapSession(path, localize, shared=True)
        except BaseException:
            self.outputs.release()
            raise
        try:
            self.mapper = build_mapper(config)
            self.map.attach(self.mapper, self.mapper.registrar, config)
        except BaseException:
            self.map.close()
            self.outputs.release()
            raise
        self.ids = KeyframeIds(self.map.first_keyframe, self.map.first_segment)
        #: held while a run's frame is tracked and handed to the mapper: one frame at a time
        self.turn = threading.Lock()
        self._tracks: dict[int, str] = {}  # track -> the run folder it writes

    def join(self, name: str, source: str) -> int:
        """A run (writing folder ``name``, of ``source``) joins: its track, and its session of the file."""
        with self.turn:
            track = len(self._tracks)
            self._tracks[track] = name
        self.map.join(track, source)
        return track

    def result_for(self, track: int) -> MapResult:
        """A run's end: its frames at the graph's poses once the work queued so far is done (the map goes on)."""
        graph = self.mapper.graph

        def read() -> tuple[dict[int, F64], list[dict[str, Any]]]:
            return graph.poses(), graph.segments_summary(graph.group_of(0) if len(self.mapper.store) else 0)

        with self.turn:  # (no robot submits while the worker is asked)
            poses, segments = self.mapper.settled(read)
            anchors = list(self.mapper.tracks.get(track, []))
        summary: dict[str, Any] = {"shared_map": str(self.outputs.folder), "keyframes": len(poses),
                                   "segments": segments, "loops_accepted": self.mapper.loops_accepted}
        return MapResult(poses, [(t, poses[k] @ T) for t, k, T in anchors], VoxelMap(self.config.mapping.map_voxel_m),
                         {}, None, None, summary)

    def close(self) -> MapResult | None:
        """Once every run has ended: the map finalized and its outputs written (each run's trajectory at the final
        poses as ``trajectory_NAME.txt``), the file's final poses; the mapper's threads end. None where no frame was
        tracked."""
        try:
            if not any(self.mapper.tracks.values()):
                return None
            mapped = self.mapper.finalize()
            self.outputs.write_map(mapped, self.mapper.graph, trajectory=False)
            poses = mapped.keyframe_poses
            for track, name in self._tracks.items():
                self.outputs.write_trajectory(f"trajectory_{name}.txt",
                                              [(t, poses[k] @ T) for t, k, T in self.mapper.tracks.get(track, [])])
            self.map.settle(self.mapper, poses)
            self.outputs.write_stats({"map": {"file": str(self.map.path), "localize": self.map.localize,
                                              "saved_keyframes": self.map.first_keyframe,
                                              "runs": sorted(self._tracks.values())},
                                      "mapping": mapped.summary})
            return mapped
        finally:
            self.mapper.close()
            self.map.close()
            self.outputs.release()
