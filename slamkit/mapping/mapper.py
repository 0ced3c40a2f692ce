"""Keyframe pose graph, loop closure and the global map, fed by the tracker's frame results.

The tracker reports each new keyframe with its edge to the previous one; the mapper adds edges to a few
recent keyframes, asks the place recognizer for loop candidates and verifies each geometrically (feature
RANSAC, then ICP) before it becomes an edge. At the end the backend optimizes the graph, and every tracked
frame's pose follows its keyframe: T_world_frame = T_world_kf (optimized) @ T_kf_frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..contract.kinds import call_plugin
from ..contract.settings import MappingSettings
from ..contract.stages import Backend, BundleAdjuster, PlaceRecognizer, SurfaceFusion
from ..core.errors import MappingError, SlamkitError
from ..core.geometry import se3_inverse, transform_points
from ..core.logs import in_run_context
from ..core.types import SurfaceMesh
from ..frontend.keyframe import Edge, Keyframe
from ..frontend.registrar import Observation, Registrar
from ..frontend.timing import StageTimer
from ..frontend.tracker import FrameResult
from .adjustment import Adjustment
from .floorplan import FloorFrame, find_floor, render_floorplan
from .graph import PoseGraph
from .keyframe_store import KeyframeSchedule, KeyframeStore, TrackerView
from .landmarks import LandmarkRows
from .surface import SurfaceBuilder
from .voxel_map import VoxelMap

__all__ = ["Anchor", "MapResult", "Mapper"]

F64 = NDArray[np.float64]
T = TypeVar("T")
#: a tracked frame's place in the map: (stamp, keyframe id, T_kf_frame)
Anchor = tuple[float, int, F64]
logger = logging.getLogger(__name__)


@dataclass
class MapResult:
    """The mapper's final state: optimized keyframe poses, every tracked frame's optimized pose (with its stamp),
    the map of the joined segments with the most keyframes (``map``) and of each other group (``apart``), the floor
    plan of ``map``, and the summary stats.json records (``summary``)."""

    keyframe_poses: dict[int, F64]
    frames: list[tuple[float, F64]]
    map: VoxelMap
    apart: dict[int, VoxelMap]
    floorplan: tuple[NDArray[np.uint8], dict[str, Any], NDArray[np.uint8]] | None  # image, metadata, grid
    floor: FloorFrame | None
    summary: dict[str, Any] = field(default_factory=dict)
    #: the surface at the final poses, where the pipeline has a ``surface`` stage (and it did not fail)
    mesh: SurfaceMesh | None = None


class Mapper:
    """Keyframe graph, loop closure and map. ``registrar`` is the mapper's own (its own plugin instances), so that
    with ``settings.background`` keyframes are processed in a worker thread while the tracker goes on; the tracker
    searches ``view``, the keyframes ``schedule`` has made visible to it at fixed frames."""

    def __init__(self, registrar: Registrar, backend: Backend[Any], place: PlaceRecognizer[Any] | None,
                 settings: MappingSettings, adjuster: BundleAdjuster[Any] | None = None,
                 surface: SurfaceFusion[Any] | None = None) -> None:
        self.registrar, self.settings = registrar, settings
        self.surface = None if surface is None else SurfaceBuilder(surface, settings)
        self.adjustment = None if adjuster is None else Adjustment(adjuster, settings)
        self.graph = PoseGraph(backend)
        self.store = KeyframeStore(registrar.registration, place, settings)
        self.view = TrackerView(self.store)
        self.background = settings.background
        #: the anchors of each track's tracked frames (a run; several where robots share the map), in its order
        self.tracks: dict[int, list[Anchor]] = {}
        self.track_of: dict[int, int] = {}  # the track each keyframe made here came from
        self.loops: list[dict[str, Any]] = []
        self.loops_accepted = 0
        self.keyframe_ms: list[float] = []
        #: called in the mapper's thread after each graph update (a live view, the map file)
        self.listeners: list[Callable[[Mapper], None]] = []
        self._worker: ThreadPoolExecutor | None = None
        self._pending: list[Future[None]] = []
        self.schedule = KeyframeSchedule(self.view, settings.keyframe_lag_frames)

    def on_frame(self, result: FrameResult, timings: dict[str, float], track: int = 0) -> None:
        """A frame the tracker of ``track`` decided on (tracks share the mapper one frame at a time)."""
        self._raise_failed()
        try:
            self._map_frame(result, timings, track)
        finally:  # (a lost frame too: the schedule counts frames)
            self.schedule.frame_done(timings)

    def _map_frame(self, result: FrameResult, timings: dict[str, float], track: int) -> None:
        if result.T_world_cam is None:
            return
        if result.new_keyframe is not None:
            self.track_of[result.new_keyframe.kf_id] = track  # (before the worker can add it)
            self.schedule.made(result.new_keyframe.kf_id, self._submit(self._add_keyframe, result.new_keyframe, timings))
        if result.revisit is not None:
            self._submit(self._add_revisit, result.revisit, timings)  # the graph is the worker's alone
        assert result.kf_id is not None and result.T_kf_cur is not None
        self.tracks.setdefault(track, []).append((result.frame.timestamp, result.kf_id, result.T_kf_cur))
        self.store.touch(result.kf_id)
        if self.surface is not None:
            self.surface.raise_failed()
            frame = result.frame
            if self.settings.surface_depth == "sensor" and result.source_frame is not None:
                frame = result.source_frame  # (set by the run before the mapper sees the frame)
            self.surface.add(frame, result.kf_id, result.T_kf_cur, keyframe=result.new_keyframe is not None)

    def _submit(self, work: Callable[[Any], None], item: Keyframe | Edge, timings: dict[str, float]) -> Future[None] | None:
        """Run graph work in the worker thread (in order), or here when not in the background; the worker's future.
        A worker's error is raised here, at the next frame after it happened, not at the end of the run."""
        with StageTimer(timings)("backend"):
            if not self.background:
                self._guarded(work, item)
                return None
            if self._worker is None:
                self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slamkit-mapper")
            self._pending = [f for f in self._pending if not f.done()]
            self._pending.append(self._worker.submit(in_run_context(self._guarded), work, item))
            return self._pending[-1]

    def _guarded(self, work: Callable[[Any], None], item: Keyframe | Edge) -> None:
        """``work(item)``, an error in it named by the keyframe it was for (the traceback goes to the run's log
        from the thread it happened in)."""
        try:
            work(item)
        except Exception as exc:
            what = (f"keyframe {item.kf_id} (frame {item.frame.index})" if isinstance(item, Keyframe)
                    else f"the {item.kind} edge {item.a}-{item.b}")
            logger.error("mapper failed on %s", what, exc_info=True)
            if isinstance(exc, SlamkitError):
                raise MappingError(f"mapping {what}: {exc}") from exc
            raise MappingError(f"mapping {what}: {type(exc).__name__}: {exc} (traceback in run.log)") from exc

    def _raise_failed(self) -> None:
        """The worker's error, if it had one (on the frame after it happened)."""
        for fut in self._pending:
            if fut.done() and fut.exception() is not None:
                fut.result()

    def wait(self) -> None:
        """Finish the queued keyframes (re-raising a worker's error) and stop the worker."""
        try:
            if self._worker is not None:
                try:
                    for fut in self._pending:
                        fut.result()
                finally:
                    self._worker.shutdown(wait=True)
                    self._worker = None
                    self._pending = []
        finally:
            self.registrar.close()
            if self.surface is not None:
                self.surface.wait()

    @property
    def anchors(self) -> list[Anchor]:
        """Every track's anchors, track after track (one run: its frames in order)."""
        return [a for anchors in list(self.tracks.values()) for a in anchors]

    def settled(self, read: Callable[[], T]) -> T:
        """``read()`` of the graph once the work queued so far is done: in the worker, the graph's only user while
        it runs (a run that shares the mapper ends while others go on); a worker's error is raised."""
        self._raise_failed()
        if self._worker is None:
            return read()
        return self._worker.submit(read).result()

    def close(self) -> None:
        """End the worker without waiting for queued keyframes (a run that stops on an error)."""
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None
            self._pending = []
        self.registrar.close()
        if self.surface is not None:
            self.surface.close()

    def preload(self, keyframes: list[Keyframe], edges: list[tuple[int, int, F64, F64, str]],
                hold: bool = False, landmarks: LandmarkRows | None = None) -> None:
        """A saved map's keyframes (in id order, going on from the store's, with their poses and segments) and its
        edges between keyframes loaded so far, before the first frame: the tracker relocalizes in them and the loop
        closures link to them; with a bundle adjustment, its ``landmarks``. ``hold``: the backend and the
        adjustment keep them where they are (a localization session)."""
        assert not self.tracks, "preload before the first frame"
        assert all(kf.kf_id == len(self.store) + i for i, kf in enumerate(keyframes)), "ids go on from the store's"
        with self.store.lock:
            self.graph.preload(keyframes, edges)
            if hold:
                for kf in keyframes:
                    self.graph.hold(kf.kf_id)
            self.graph.update()
            if self.adjustment is not None:
                self.adjustment.preload(keyframes, landmarks or LandmarkRows.empty(), self.graph.poses(), edges, hold)
            for kf in keyframes:
                self.store.insert(kf)
                if kf.kf_id > 0:
                    self.store.drop_images(kf.kf_id - 1)
            self.schedule.preloaded()

    def link(self, kf: Keyframe) -> list[dict[str, Any]]:
        """Loop closures of ``kf``, the newest keyframe in the store (a map being merged into another): candidates
        from the place recognizer, verified geometrically, accepted ones added to the graph. What was tried."""
        assert self.store.place is not None and self.store.records[-1].kf is kf
        n = len(self.loops)
        with self.store.lock:
            self._loop_closures(kf, self.graph.poses())
            self.graph.update()
        return self.loops[n:]

    # -- a new keyframe ----------------------------------------------------------------------------------
    def _add_keyframe(self, kf: Keyframe) -> None:
        t0 = time.perf_counter()
        with self.store.lock:  # relocalization (the tracker's thread) reads the keyframes and the place index
            self.graph.add_keyframe(kf)
            estimate = self.graph.poses()
            self._local_edges(kf, estimate)
            if self.store.place is not None and kf.kf_id > 0:
                self._loop_closures(kf, estimate)
            self.graph.update()
            self.store.insert(kf)
            if kf.kf_id > 0:  # the keyframe before it: its images are needed no more
                self.store.drop_images(kf.kf_id - 1)
        if self.adjustment is not None:
            self.adjustment.add_keyframe(kf, self.graph.poses(), self.graph.measurements)
        self.keyframe_ms.append((time.perf_counter() - t0) * 1e3)
        logger.debug("keyframe %d (frame %d) mapped in %.0f ms", kf.kf_id, kf.frame.index, self.keyframe_ms[-1])
        self._updated()

    def _add_revisit(self, edge: Edge) -> None:
        self.graph.add_revisit(edge)
        self._updated()

    def _updated(self) -> None:
        if self.surface is not None:
            self.surface.update(self.graph.poses())
        for listener in list(self.listeners):  # (runs that share the mapper join and leave from their threads)
            listener(self)

    def _local_edges(self, kf: Keyframe, estimate: dict[int, F64]) -> None:
        """Edges to a few earlier keyframes (RGBDSLAMv2-style), seeded with the current estimate."""
        for record in self.store.records[-(self.settings.local_edges + 1):-1][::-1]:
            other = record.kf
            self.store.touch(other.kf_id)
            guess = se3_inverse(estimate[other.kf_id]) @ kf.T_world_kf
            apart = self.graph.group(other.segment) != self.graph.group(kf.segment)  # a join needs a loop's evidence
            edge = self._verify(kf, other, guess, min_inliers=self.settings.loop_min_inliers if apart else 0)
            if edge is not None:
                self.graph.add_verified(other.kf_id, kf.kf_id, edge[0], edge[1], "local")

    def _loop_closures(self, kf: Keyframe, estimate: dict[int, F64]) -> None:
        """Appearance candidates, then geometric verification; keyframes of segments not joined to this one are
        candidates however recent (a loop there is what places the segment)."""
        s, place = self.settings, self.store.place
        assert place is not None
        # (at most loop_min_separation - 1 recent ones are dropped, so that many more are asked for)
        near = call_plugin(place, "query", kf.frame, kf.features, kf.kf_id - 1, s.loop_candidates + s.loop_min_separation)
        far = [(c, score) for c, score in near if (kf.kf_id > s.loop_min_separation and c <= kf.kf_id - s.loop_min_separation)
               or self.graph.group_of(c) != self.graph.group(kf.segment)]
        for cand, score in far[:s.loop_candidates]:
            entry: dict[str, Any] = {"keyframe": kf.kf_id, "candidate": cand, "similarity": round(score, 3)}
            if score < s.loop_min_similarity:
                entry.update(accepted=False, reason=f"similarity {score:.2f} < mapping.loop_min_similarity")
            else:
                guess = se3_inverse(estimate[cand]) @ kf.T_world_kf
                self.store.touch(cand)
                info: dict[str, Any] = {}
                edge = self._verify(kf, self.store[cand], guess, s.loop_min_inliers, info)
                entry.update(info)
                entry["accepted"] = edge is not None
                self.loops_accepted += edge is not None
                if edge is not None:
                    self.graph.add_verified(cand, kf.kf_id, edge[0], edge[1], "loop")
                    logger.info("loop closed: keyframe %d (frame %d) to keyframe %d, %s inliers", kf.kf_id,
                                kf.frame.index, cand, info.get("n_inliers"))
            self.loops.append(entry)

    def _verify(
        self, kf: Keyframe, other: Keyframe, guess: F64, min_inliers: int, info: dict[str, Any] | None = None
    ) -> tuple[F64, F64] | None:
        """Register keyframe ``kf`` to ``other``: (T_other_kf, information) or None; what was tried goes into
        ``info``."""
        out = self.registrar.register(Observation(kf.frame, kf.features, kf.prepared, 1.0), other, guess,
                                      min_inliers=min_inliers)
        n_inliers = out.n_inliers or 0
        if info is not None:
            info.update({k: v for k, v in (("n_matches", out.n_matches), ("n_inliers", out.n_inliers),
                                           ("method", out.method)) if v is not None})
            if out.icp is not None:
                info["icp_fitness"] = out.icp.fitness
        why = None
        if min_inliers and n_inliers < min_inliers:  # (the registrar stopped before ICP)
            why = f"{n_inliers} inliers < mapping.loop_min_inliers={min_inliers}"
        elif not out.success:
            why = out.reason
        elif min_inliers and self.registrar.registration is not None and out.method != "icp":
            why = "ICP did not confirm the feature estimate"
        if why is not None:
            if info is not None:
                info["reason"] = why
            return None
        assert out.T is not None and out.information is not None
        return out.T, out.information

    # -- the end -----------------------------------------------------------------------------------------
    def finalize(self) -> MapResult:
        """Finish the queued work, optimize the graph, fuse the map and draw the floor plan."""
        self.wait()
        poses = self.graph.finalize()
        if self.adjustment is not None:
            poses = self.adjustment.finish(poses, self.graph.measurements)
        anchors = self.anchors
        frames = [(stamp, poses[k] @ T) for stamp, k, T in anchors]
        main, maps = _group_maps(self.store, self.graph, poses, self.settings.map_voxel_m)
        vmap = maps.pop(main, VoxelMap(self.settings.map_voxel_m))
        plan, floor = None, None
        if len(vmap):
            cams = np.array([poses[k] @ T for _, k, T in anchors if self.graph.group_of(k) == main])
            floor = find_floor(vmap.points, cams)
            rays = [(poses[r.kf.kf_id], r.cloud_cam) for r in self.store.records if self.graph.group_of(r.kf.kf_id) == main]
            plan = render_floorplan(vmap.points, cams[:, :3, 3], floor, self.settings.floorplan_cell_m, rays)
        apart = {g: m for g, m in maps.items() if len(m)}
        summary = self._summary(main, vmap, floor)
        mesh = None
        if self.surface is not None:
            try:  # (as map.ply: a segment apart is placed by a guess only)
                mesh = self.surface.finish({k: T for k, T in poses.items() if self.graph.group_of(k) == main})
            except SlamkitError as exc:  # the map and the trajectory stand without it
                summary["surface"] = {"error": str(exc) if isinstance(exc, MappingError) else f"surface: {exc}"}
            else:
                summary["surface"] = self.surface.summary(mesh)
        return MapResult(poses, frames, vmap, apart, plan, floor, summary, mesh)

    def _summary(self, main: int, vmap: VoxelMap, floor: FloorFrame | None) -> dict[str, Any]:
        return {
            "keyframes": len(self.store),
            "loop_candidates": self.loops,
            "loops_accepted": self.loops_accepted,
            "revisits": self.graph.revisits,
            "released": self.store.released,
            "segments": self.graph.segments_summary(main),
            "joins": self.graph.joins,
            "bundle_adjustment": None if self.adjustment is None else self.adjustment.summary(),
            "graph_file": None,  # the run's outputs fill it in when they write the graph
            "map_points": len(vmap),
            "map_bytes": vmap.nbytes,
            "floor": None if floor is None else floor.summary(),
            "edges": self.graph.edge_residuals(),
            "keyframe_ms": {"median": float(np.median(self.keyframe_ms)), "max": float(np.max(self.keyframe_ms)),
                            "background": self.background} if self.keyframe_ms else None,
        }


def _group_maps(store: KeyframeStore, graph: PoseGraph, poses: dict[int, F64], voxel_m: float) -> tuple[int, dict[int, VoxelMap]]:
    """The map of each group of joined segments at ``poses``, and which group is the map: the one with the most
    keyframes (any other is placed only by a guess, so it is a map of its own)."""
    groups: dict[int, list[Any]] = {}
    for r in store.records:
        groups.setdefault(graph.group(r.kf.segment), []).append(r)
    maps = {g: VoxelMap(voxel_m) for g in groups}
    for g, records in groups.items():
        for r in records:
            maps[g].add(transform_points(poses[r.kf.kf_id], r.cloud_cam), r.colors)
    return max(groups, key=lambda g: len(groups[g]), default=0), maps
