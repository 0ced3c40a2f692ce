"""Keyframe pose graph, loop closure and the global map, fed by the odometry's frame results.

The odometry reports each new keyframe with its edge to the previous one; the mapper adds edges to a few
recent keyframes, asks the place recognizer for loop candidates and verifies each geometrically (feature
RANSAC, then ICP) before it becomes an edge. At the end the backend optimizes the graph, and every tracked
frame's pose follows its keyframe: T_world_frame = T_world_kf (optimized) @ T_kf_frame.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import MappingSettings
from .floorplan import find_floor, render_floorplan
from .geometry import frame_points, se3_inverse, transform_points, voxel_keys
from .pipeline import FrameResult, Keyframe, Odometry, Registered, StageTimer, failure_reason
from .stages import Backend, PlaceRecognizer
from .trajectory import TrajectoryWriter

__all__ = ["Mapper", "VoxelMap"]

F64 = NDArray[np.float64]


class VoxelMap:
    """A coloured point map fused on a voxel grid: one centroid and mean colour per occupied voxel.

    Memory is bounded by the occupied volume of the scene, not by how many clouds were added.
    """

    def __init__(self, voxel: float) -> None:
        self.voxel = voxel
        self._keys = np.zeros(0, np.int64)
        self._sum = np.zeros((0, 3))
        self._col = np.zeros((0, 3))
        self._n = np.zeros(0)

    def add(self, points_world: F64, colors: NDArray[np.uint8]) -> None:
        if len(points_world) == 0:
            return
        keys = np.concatenate([self._keys, voxel_keys(points_world, self.voxel)])
        uniq, inv = np.unique(keys, return_inverse=True)
        m = len(uniq)
        w = np.concatenate([self._n, np.ones(len(points_world))])
        s = np.concatenate([self._sum, points_world])
        c = np.concatenate([self._col, colors.astype(np.float64)])
        self._n = np.bincount(inv, weights=w, minlength=m).astype(np.float64, copy=False)  # float (weights); typed int
        self._sum = np.stack([np.bincount(inv, weights=s[:, a], minlength=m) for a in range(3)], axis=1)
        self._col = np.stack([np.bincount(inv, weights=c[:, a], minlength=m) for a in range(3)], axis=1)
        self._keys = uniq

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def points(self) -> F64:
        return self._sum / self._n[:, None]

    @property
    def colors_bgr(self) -> NDArray[np.uint8]:
        return np.clip(self._col / self._n[:, None], 0, 255).astype(np.uint8)

    @property
    def nbytes(self) -> int:
        return self._keys.nbytes + self._sum.nbytes + self._col.nbytes + self._n.nbytes

    def write_ply(self, path: Path) -> None:
        from plyfile import PlyData, PlyElement

        pts, col = self.points, self.colors_bgr
        v = np.empty(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
        v["x"], v["y"], v["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        v["red"], v["green"], v["blue"] = col[:, 2], col[:, 1], col[:, 0]
        PlyData([PlyElement.describe(v, "vertex")], byte_order="<").write(str(path))


@dataclass
class _KeyframeRecord:
    """What is kept of a keyframe after it stops being the odometry's reference."""

    kf: Keyframe
    cloud_cam: NDArray[np.float32]
    colors: NDArray[np.uint8]


@dataclass
class Mapper:
    """Keyframe graph, loop closure and map. ``verifier`` is an :class:`Odometry` of its own (its own plugin
    instances), so that with ``background=True`` keyframes are processed in a worker thread, off the
    per-frame path, while the tracker goes on."""

    verifier: Odometry
    backend: Backend
    place: PlaceRecognizer | None
    settings: MappingSettings
    background: bool = False
    keyframes: list[_KeyframeRecord] = field(default_factory=list)
    anchors: list[tuple[float, int, F64]] = field(default_factory=list)
    loops: list[dict[str, Any]] = field(default_factory=list)
    revisits: int = 0
    _revisit_pairs: set[tuple[int, int]] = field(default_factory=set)
    #: segment of each keyframe, and the segments joined by verified edges (union-find parents)
    _segment: dict[int, int] = field(default_factory=dict)
    _joined: dict[int, int] = field(default_factory=dict)
    joins: list[dict[str, Any]] = field(default_factory=list)
    odometry_writer: TrajectoryWriter | None = None
    keyframe_ms: list[float] = field(default_factory=list)
    #: keyframe id -> the newest keyframe id when it was last registered against (mapping.hot_keyframes)
    _last_used: dict[int, int] = field(default_factory=dict)
    _newest: int = 0
    released: int = 0
    _worker: ThreadPoolExecutor | None = None
    _pending: list[Future[None]] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_frame(self, result: FrameResult, timings: dict[str, float]) -> None:
        if result.T_world_cam is None:
            return
        if self.odometry_writer is not None:
            self.odometry_writer.write(result.frame.timestamp, result.T_world_cam)
        if result.new_keyframe is not None:
            self._submit(self._add_keyframe, result.new_keyframe, timings)
        if result.revisit is not None:
            self._submit(self._add_revisit, result.revisit, timings)
        assert result.kf_id is not None and result.T_kf_cur is not None
        self.anchors.append((result.frame.timestamp, result.kf_id, result.T_kf_cur))
        self._touch(result.kf_id)

    def _touch(self, kf_id: int) -> None:
        """``kf_id`` is being registered against: keep its registration structures (mapping.hot_keyframes)."""
        self._newest = max(self._newest, kf_id)
        self._last_used[kf_id] = self._newest

    def _release_unused(self) -> None:
        """Give back the registration structures of the inserted keyframes unused while mapping.hot_keyframes newer
        ones came (the tracker touches its current keyframe every frame, and any it tries)."""
        hot, registration = self.settings.hot_keyframes, self.verifier.registration
        if hot is None or registration is None:
            return
        inserted = len(self.keyframes)
        for kf_id, used in list(self._last_used.items()):
            if used <= self._newest - hot and kf_id < inserted:
                del self._last_used[kf_id]
                registration.release(self.keyframes[kf_id].kf.prepared)
                self.released += 1

    def _submit(self, work: Any, item: Any, timings: dict[str, float]) -> None:
        """Run graph work in the worker thread (in order), or here when not in the background."""
        with StageTimer(timings)("backend"):
            if not self.background:
                work(item)
                return
            if self._worker is None:
                self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slamkit-mapper")
            self._pending = [f for f in self._pending if not f.done() or f.exception()]
            self._pending.append(self._worker.submit(work, item))

    def _add_revisit(self, edge: tuple[int, int, F64, F64]) -> None:
        """One edge per pair of keyframes: a camera going back and forth returns between the same two
        again and again, and repeating the edge would only grow the graph (and overweight that pair)."""
        a, b, T_a_b, information = edge
        self.revisits += 1
        pair = (min(a, b), max(a, b))
        if pair in self._revisit_pairs:
            return
        self._revisit_pairs.add(pair)
        self.backend.add_edge(a, b, T_a_b, information, self._kind(a, b, "revisit"))  # the backend is the worker's alone
        self.backend.update()

    def nearest_keyframes(self, T_world_cam: F64, segment: int = 0, n: int = 3) -> list[Keyframe]:
        """The ``n`` keyframes of ``segment`` whose poses (as tracked) are nearest to ``T_world_cam``: translation
        plus rotation angle at one metre of lever; for the odometry's return to an earlier keyframe (another
        segment's tracked poses are in a frame of their own)."""
        records = [r for r in list(self.keyframes) if r.kf.segment == segment]  # a copy: the worker only appends
        if not records:
            return []
        T = np.stack([r.kf.T_world_kf for r in records])
        dt = np.linalg.norm(T[:, :3, 3] - T_world_cam[:3, 3], axis=1)
        cos = (np.einsum("nij,ij->n", T[:, :3, :3], T_world_cam[:3, :3]) - 1) / 2
        order = np.argsort(dt + np.arccos(np.clip(cos, -1, 1)))[:n]
        for i in order:
            self._touch(records[i].kf.kf_id)  # the tracker registers against them next
        return [records[i].kf for i in order]

    def wait(self) -> None:
        """Finish the queued keyframes (re-raising a worker's error) and stop the worker."""
        if self._worker is not None:
            try:
                for fut in self._pending:
                    fut.result()
            finally:
                self._worker.shutdown(wait=True)
                self._worker = None
                self._pending = []

    def _add_keyframe(self, kf: Keyframe) -> None:
        t0 = time.perf_counter()
        with self._lock:  # relocalization (main thread) reads the keyframes and the place index
            self._insert_keyframe(kf)
        self.keyframe_ms.append((time.perf_counter() - t0) * 1e3)

    def relocalize(
        self, registrar: Odometry, frame: Any, features: Any, prepared: Any, rec: dict[str, Any]
    ) -> tuple[Keyframe, Registered] | None:
        """Register a frame the tracker lost to the earlier keyframes that look most alike (verified like a
        loop closure); ``registrar`` is the caller's odometry (its plugin instances, its thread)."""
        if self.place is None:
            return None
        with self._lock:
            records = list(self.keyframes)
            cands = self.place.query(frame, features, len(records) - 1, self.settings.loop_candidates + 1) if records else []
        tried = []
        for kf_id, score in cands:
            if score < self.settings.loop_min_similarity:
                continue
            other = records[kf_id].kf
            self._touch(kf_id)
            r: dict[str, Any] = {}
            out = registrar.register(frame, features, prepared, other, np.eye(4), r)
            tried.append(kf_id)
            if out is not None and r.get("n_inliers", 0) >= self.settings.loop_min_inliers:
                rec.update(relocalized_to=kf_id, method=r.get("method"), n_inliers=r.get("n_inliers"))
                return other, out
        rec["relocalization"] = f"no earlier keyframe confirmed (tried {tried or 'none'})"
        return None

    def _group(self, segment: int) -> int:
        while self._joined.get(segment, segment) != segment:
            segment = self._joined[segment]
        return segment

    def _kind(self, a: int, b: int, kind: str) -> str:
        """``kind`` for a verified edge between keyframes ``a`` and ``b``, or "join" if it is the first between
        their segments (which it joins)."""
        ga, gb = self._group(self._segment[a]), self._group(self._segment[b])
        if ga == gb:
            return kind
        self._joined[max(ga, gb)] = min(ga, gb)
        self.joins.append({"segments": sorted((self._segment[a], self._segment[b])), "keyframes": [a, b], "by": kind})
        return "join"

    def _insert_keyframe(self, kf: Keyframe) -> None:
        s = self.settings
        self.backend.add_keyframe(kf.kf_id, kf.T_world_kf)
        self._segment[kf.kf_id] = kf.segment
        if kf.kf_id > 0:
            assert kf.T_prev_kf is not None and kf.ref_id is not None
            if kf.information is None:  # a new segment: placed where tracking was lost, no measurement
                self.backend.add_edge(kf.ref_id, kf.kf_id, kf.T_prev_kf, np.zeros((6, 6)), "segment")
            else:
                self.backend.add_edge(kf.ref_id, kf.kf_id, kf.T_prev_kf, kf.information, "odometry")
        estimate = self.backend.poses()
        # edges to a few earlier keyframes (RGBDSLAMv2-style), seeded with the current estimate
        for other in self.keyframes[-(s.local_edges + 1):-1][::-1]:
            self._touch(other.kf.kf_id)
            guess = se3_inverse(estimate[other.kf.kf_id]) @ kf.T_world_kf
            apart = self._group(other.kf.segment) != self._group(kf.segment)  # a join needs a loop's evidence
            edge = self._verify(kf, other.kf, guess, min_inliers=s.loop_min_inliers if apart else 0)
            if edge is not None:
                self.backend.add_edge(other.kf.kf_id, kf.kf_id, edge[0], edge[1], self._kind(other.kf.kf_id, kf.kf_id, "local"))
        # loop closure: appearance candidates, then geometric verification; keyframes of segments not joined to
        # this one are candidates however recent (a loop there is what places the segment)
        if self.place is not None and kf.kf_id > 0:
            # (at most loop_min_separation - 1 recent ones are dropped, so that many more are asked for)
            near = self.place.query(kf.frame, kf.features, kf.kf_id - 1, s.loop_candidates + s.loop_min_separation)
            far = [(c, score) for c, score in near if (kf.kf_id > s.loop_min_separation and c <= kf.kf_id - s.loop_min_separation)
                   or self._group(self._segment[c]) != self._group(kf.segment)]
            for cand, score in far[:s.loop_candidates]:
                entry: dict[str, Any] = {"keyframe": kf.kf_id, "candidate": cand, "similarity": round(score, 3)}
                if score < s.loop_min_similarity:
                    entry.update(accepted=False, reason=f"similarity {score:.2f} < mapping.loop_min_similarity")
                else:
                    guess = se3_inverse(estimate[cand]) @ kf.T_world_kf
                    self._touch(cand)
                    info: dict[str, Any] = {}
                    edge = self._verify(kf, self.keyframes[cand].kf, guess, s.loop_min_inliers, info)
                    entry.update(info)
                    entry["accepted"] = edge is not None
                    if edge is not None:
                        self.backend.add_edge(cand, kf.kf_id, edge[0], edge[1], self._kind(cand, kf.kf_id, "loop"))
                self.loops.append(entry)
        if self.place is not None:
            self.place.add(kf.kf_id, kf.frame, kf.features)
        self.backend.update()
        # the keyframe's share of the map: one coloured point per map voxel, in the keyframe's camera frame
        # (every second pixel is still denser than the map voxels at indoor range; one 1-D voxel key per point)
        pts, idx = frame_points(kf.frame, 2, 0.0, s.map_max_depth_m)
        keep = np.unique(voxel_keys(pts, s.map_voxel_m), return_index=True)[1]
        colors = kf.frame.color.reshape(-1, 3)[idx[keep]]
        self.keyframes.append(_KeyframeRecord(kf, pts[keep], colors))
        self._release_unused()  # (on_frame touched the new keyframe)
        if len(self.keyframes) >= 2:
            # the previous keyframe is no longer anybody's reference: later verifications use only its features
            # and prepared cloud, so its images go (about 2 MB a keyframe at 640x480)
            prev = self.keyframes[-2].kf
            prev.frame = replace(prev.frame, color=np.zeros((1, 1, 3), np.uint8), depth_m=np.zeros((1, 1), np.float32))

    def _segments_summary(self, main: int) -> list[dict[str, Any]]:
        """Per segment: its first keyframe, how many keyframes it has, and whether it is in the map (joined to
        the main group) or only placed where tracking was lost."""
        out = []
        for seg in sorted(set(self._segment.values())):
            kfs = [k for k, s in self._segment.items() if s == seg]
            out.append({"segment": seg, "first_keyframe": min(kfs), "keyframes": len(kfs),
                        "in_map": self._group(seg) == main})
        return out

    def _verify(
        self, kf: Keyframe, other: Keyframe, guess: F64, min_inliers: int, info: dict[str, Any] | None = None
    ) -> tuple[F64, F64] | None:
        """Register keyframe ``kf`` to ``other``: (T_other_kf, information) or None."""
        rec: dict[str, Any] = {}
        out = self.verifier.register(kf.frame, kf.features, kf.prepared, other, guess, rec)
        if info is not None:
            info.update({k: rec[k] for k in ("n_matches", "n_inliers", "method") if k in rec})
            if "icp" in rec:
                info["icp_fitness"] = rec["icp"]["fitness"]
        if out is None:
            if info is not None:
                info["reason"] = failure_reason(rec)
            return None
        if min_inliers and rec.get("n_inliers", 0) < min_inliers:
            if info is not None:
                info["reason"] = f"{rec.get('n_inliers', 0)} inliers < mapping.loop_min_inliers={min_inliers}"
            return None
        if min_inliers and self.verifier.registration is not None and rec.get("method") != "icp":
            if info is not None:
                info["reason"] = "ICP did not confirm the feature estimate"
            return None
        return out.T, out.information

    def finalize(self, out: Path) -> dict[str, Any]:
        self.wait()
        poses = self.backend.finalize()
        with TrajectoryWriter(out / "trajectory.txt") as traj:
            for stamp, kf_id, T_kf_cur in self.anchors:
                traj.write(stamp, poses[kf_id] @ T_kf_cur)
        saved = self.backend.save(out / "keyframes.g2o")
        # the map: the joined segments with the most keyframes; any other is placed only by a guess, so it goes
        # to a file of its own
        groups: dict[int, list[_KeyframeRecord]] = {}
        for r in self.keyframes:
            groups.setdefault(self._group(r.kf.segment), []).append(r)
        main = max(groups, key=lambda g: len(groups[g]), default=0)
        vmap = VoxelMap(self.settings.map_voxel_m)
        for g, records in groups.items():
            part = vmap if g == main else VoxelMap(self.settings.map_voxel_m)
            for r in records:
                part.add(transform_points(poses[r.kf.kf_id], r.cloud_cam), r.colors)
            if g != main and len(part):
                part.write_ply(out / f"map_segment{g}.ply")
        floor = None
        if len(vmap):
            vmap.write_ply(out / "map.ply")
            cams = np.array([poses[k] @ T for _, k, T in self.anchors if self._group(self._segment[k]) == main])
            frame = find_floor(vmap.points, cams)
            render_floorplan(vmap.points, cams[:, :3, 3], frame, self.settings.floorplan_cell_m, out / "floorplan.png")
            floor = {"seen": frame.floor_seen, "support": round(frame.support, 3)}
        self.map = vmap
        self.poses = poses
        return {
            "keyframes": len(self.keyframes),
            "loop_candidates": self.loops,
            "loops_accepted": sum(1 for lp in self.loops if lp.get("accepted")),
            "revisits": self.revisits,
            "released": self.released,
            "segments": self._segments_summary(main),
            "joins": self.joins,
            "graph_file": saved.name if saved else None,
            "map_points": len(vmap),
            "map_bytes": vmap.nbytes,
            "floor": floor,
            "edges": self.backend.edge_residuals(),
            "keyframe_ms": {"median": float(np.median(self.keyframe_ms)), "max": float(np.max(self.keyframe_ms)),
                            "background": self.background} if self.keyframe_ms else None,
        }
