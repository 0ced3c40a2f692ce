"""A live view of a run: a ``RunObserver`` that copies what it needs off the frame path into a bounded queue, and a
thread that hands it to a backend (Foxglove, Rerun). The tracker never waits for a viewer: when the queue is full
the oldest frame update is dropped (counted in stats.json, ``view``); keyframes, graph updates and the end are
never dropped (a graph update replaces the one still waiting, and so does the surface's mesh)."""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Protocol

import numpy as np

from ..core.types import StampedPose, SurfaceMesh
from ..frontend.record import FrameRecord
from ..frontend.tracker import FrameResult
from ..mapping.keyframe_store import KeyframeRecord
from ..mapping.mapper import MapResult
from ..session.run import Run
from .scene import FinalUpdate, FrameUpdate, GraphUpdate, KeyframeUpdate, MeshUpdate, StartUpdate, keyframe_cloud

__all__ = ["LiveView", "ViewBackend"]

#: points drawn per saved keyframe (a live keyframe's cloud is every cloud_step-th pixel: 4,800 at 640x480)
SAVED_POINTS = 5000


class ViewBackend(Protocol):
    """What draws a view; called from the view's thread only."""

    def start(self, u: StartUpdate) -> None: ...
    def frame(self, u: FrameUpdate) -> None: ...
    def keyframe(self, u: KeyframeUpdate) -> None: ...
    def graph(self, u: GraphUpdate) -> None: ...
    def mesh(self, u: MeshUpdate) -> None: ...
    def final(self, u: FinalUpdate) -> None: ...
    def log(self, level: str, text: str, stamp: float) -> None: ...
    def where(self) -> str: ...
    def serving(self) -> bool: ...
    def republish(self) -> None: ...
    def close(self) -> None: ...


class LiveView:
    """Watches a run for ``backend``; ``queue`` frame updates wait at most."""

    def __init__(self, backend: ViewBackend, queue: int = 8, cloud_step: int = 8) -> None:
        self.backend, self.max_frames, self.cloud_step = backend, queue, cloud_step
        self._items: deque[tuple[str, Any]] = deque()
        self._graph: GraphUpdate | None = None
        self._mesh: MeshUpdate | None = None
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.published = 0
        self.publish_ms: list[float] = []
        self.observe_ms: list[float] = []  # time the run's thread spent handing frames over
        self._frames_waiting = 0
        self._keyframes = 0
        self._loops = 0
        self._run: Run | None = None
        self._drawn: set[int] = set()  # keyframes of the map not the run's own, drawn (saved, other robots')
        self._was_lost = False
        self._t0 = time.perf_counter()
        self.backend_error: str | None = None
        self._thread = threading.Thread(target=self._loop, name="slamkit-view", daemon=True)
        self._thread.start()

    # -- RunObserver: on the run's threads, no work beyond a copy ---------------------------------------------
    def on_start(self, run: Run, ground_truth: list[StampedPose] | None) -> None:
        camera = run.camera.camera if run.camera is not None else None
        self._put("start", StartUpdate(camera, ground_truth))
        gt = f", ground truth of {len(ground_truth)} poses" if ground_truth else ", no ground truth"
        self._put("log", ("info", f"run started into {run.outputs.folder}{gt}", time.time()))
        if run.mapper is not None and run.mapper.surface is not None:  # the mesh as it grows
            run.mapper.surface.listeners.append(self._on_mesh)
        self._run = run
        if run.map is not None and run.mapper is not None and len(run.mapper.store):
            self._saved_map(run)

    def _saved_map(self, run: Run) -> None:
        """The map a session starts from (saved, and, where robots share it, what the others mapped so far): its
        keyframes' shares of the map (the store keeps them; the frames' images are gone once inserted), drawn before
        the first frame, where the graph updates move them."""
        assert run.map is not None and run.mapper is not None
        saved = list(run.mapper.store.records)
        for r in saved:
            self._put_keyframe_of_map(r, r.kf.T_world_kf)
        self._put("log", ("info", f"map {run.map.path}: {len(saved)} saved keyframes", time.time()))

    def _put_keyframe_of_map(self, record: KeyframeRecord, T_world_kf: Any) -> None:
        step = max(1, len(record.cloud_cam) // SAVED_POINTS)
        self._drawn.add(record.kf.kf_id)
        self._put("saved", KeyframeUpdate(record.kf.kf_id, record.kf.frame.timestamp, np.array(T_world_kf),
                                          record.cloud_cam[::step].copy(), record.colors[::step, ::-1].copy()))

    def _others(self, poses: dict[int, Any]) -> None:
        """Where robots share the map: the keyframes the others made since the last graph update, drawn as the saved
        ones are (in the mapper's thread, which has inserted them)."""
        run = self._run
        if run is None or run.map is None or run.mapper is None:
            return
        mapper = run.mapper
        for k in sorted(k for k in poses if k not in self._drawn and mapper.track_of.get(k, run.track) != run.track):
            self._put_keyframe_of_map(mapper.store.records[k], poses[k])

    def on_frame(self, run: Run, result: FrameResult) -> None:
        t0 = time.perf_counter()
        self._on_frame(run, result)
        self.observe_ms.append((time.perf_counter() - t0) * 1e3)

    def _on_frame(self, run: Run, result: FrameResult) -> None:
        f, rec = result.frame, result.record
        s = run.result
        if result.new_keyframe is not None:
            self._keyframes += 1
            kf = result.new_keyframe
            self._put("keyframe", (kf.kf_id, kf.frame, kf.T_world_kf.copy()))
        loops = run.mapper.loops_accepted if run.mapper else 0
        status = {"index": f.index, "stamp": f.timestamp, "status": rec.status, "reason": rec.reason,
                  "method": rec.method, "frames": s.frames, "tracked": s.tracked, "lost": s.lost,
                  "keyframes": self._keyframes, "loop_closures": loops,
                  "fps": round(s.frames / max(time.perf_counter() - self._t0, 1e-9), 2),
                  "ms": {k: round(float(v), 2) for k, v in rec.timings_ms.items()},
                  "view_dropped": self.dropped}
        self._events(status, loops, rec)
        T = None if result.T_world_cam is None else result.T_world_cam.copy()
        self._put("frame", FrameUpdate(f.index, f.timestamp, f.color, f.depth_m, f.camera, T, result.keypoints,
                                       result.inliers, status))

    def on_graph(self, poses: dict[int, Any], edges: list[tuple[int, int, str]]) -> None:
        self._others(poses)  # (queued before the graph that names them)
        with self._cond:
            self._graph = GraphUpdate(dict(poses), edges)
            self._cond.notify_all()

    def _on_mesh(self, mesh: SurfaceMesh) -> None:
        """In the surface's thread, after a fusion: the mesh so far (replacing one still waiting)."""
        with self._cond:
            self._mesh = MeshUpdate.of(mesh)
            self._cond.notify_all()

    def on_finish(self, run: Run, mapped: MapResult | None) -> None:
        surface = run.mapper.surface if run.mapper is not None else None
        if surface is not None and self._on_mesh in surface.listeners:  # (a shared map's surface goes on)
            surface.listeners.remove(self._on_mesh)
        s = run.result
        pts = np.zeros((0, 3), np.float32)
        cols = np.zeros((0, 3), np.uint8)
        plan = None
        if mapped is not None and len(mapped.map):
            pts, cols = mapped.map.points.astype(np.float32), mapped.map.colors_bgr[:, ::-1].copy()
            plan = mapped.floorplan[0] if mapped.floorplan is not None else None
        status = {"frames": s.frames, "tracked": s.tracked, "lost": s.lost, "keyframes": self._keyframes,
                  "evaluation": (s.evaluation or {}).get("ate"), "finished": True}
        ate = ((s.evaluation or {}).get("ate") or {}).get("rmse_m")
        self._put("log", ("info", f"run finished: {s.frames} frames, {s.tracked} tracked, {s.lost} lost"
                          + (f", ATE {ate * 100:.2f} cm" if ate is not None else ""), s.poses[-1].timestamp if s.poses else 0.0))
        mesh = MeshUpdate.of(mapped.mesh) if mapped is not None and mapped.mesh is not None and len(mapped.mesh) else None
        self._put("final", FinalUpdate([(p.timestamp, p.T_world_cam) for p in s.poses], pts, cols, status, plan, mesh))

    def _events(self, status: dict[str, Any], loops: int, rec: FrameRecord) -> None:
        lost = status["status"] != "ok"
        stamp = status["stamp"]
        if lost and not self._was_lost:
            self._put("log", ("warning", f"frame {status['index']}: tracking lost ({rec.reason or 'no pose'})", stamp))
        elif not lost and self._was_lost:
            how = "a new segment" if rec.method == "new_segment" else "relocalized"
            self._put("log", ("info", f"frame {status['index']}: tracking back ({how})", stamp))
        if loops > self._loops:
            self._put("log", ("info", f"frame {status['index']}: loop closure ({loops} so far)", stamp))
        self._was_lost, self._loops = lost, loops

    # -- the queue ----------------------------------------------------------------------------------------------
    def _put(self, kind: str, item: Any) -> None:
        with self._cond:
            if kind == "frame":
                if self._frames_waiting >= self.max_frames:
                    for i, (k, _) in enumerate(self._items):
                        if k == "frame":
                            del self._items[i]
                            break
                    self._frames_waiting -= 1
                    self.dropped += 1
                self._frames_waiting += 1
            self._items.append((kind, item))
            self._cond.notify_all()

    def _next(self) -> tuple[str, Any] | None:
        with self._cond:
            while not self._items and self._graph is None and self._mesh is None:
                if self._closed:
                    return None
                self._cond.wait(0.1)
            # (a keyframe first: the graph names it)
            ahead = not self._items or self._items[0][0] not in ("keyframe", "saved")
            if self._graph is not None and ahead:
                g, self._graph = self._graph, None
                return "graph", g
            if self._mesh is not None and ahead:
                m, self._mesh = self._mesh, None
                return "mesh", m
            kind, item = self._items.popleft()
            if kind == "frame":
                self._frames_waiting -= 1
            return kind, item

    def _loop(self) -> None:
        while (nxt := self._next()) is not None:
            kind, item = nxt
            t0 = time.perf_counter()
            try:
                self._publish(kind, item)
            except Exception as exc:  # a viewer's failure never ends the run
                self.backend_error = f"{type(exc).__name__}: {exc}"
            if kind == "frame":
                self.publish_ms.append((time.perf_counter() - t0) * 1e3)
            self.published += 1

    def _publish(self, kind: str, item: Any) -> None:
        b = self.backend
        if kind == "start":
            b.start(item)
        elif kind == "frame":
            b.frame(item)
        elif kind == "keyframe":
            kf_id, frame, T = item
            pts, rgb = keyframe_cloud(frame, self.cloud_step)
            b.keyframe(KeyframeUpdate(kf_id, frame.timestamp, T, pts, rgb))
        elif kind == "saved":
            b.keyframe(item)
        elif kind == "graph":
            b.graph(item)
        elif kind == "mesh":
            b.mesh(item)
        elif kind == "final":
            b.final(item)
        elif kind == "log":
            b.log(*item)

    def drain(self, timeout_s: float = 60.0) -> None:
        """Wait until everything queued has been published."""
        deadline = time.monotonic() + timeout_s
        while (self._items or self._graph is not None or self._mesh is not None) and time.monotonic() < deadline:
            time.sleep(0.02)

    def counts(self) -> dict[str, Any]:
        ms = self.publish_ms
        obs = self.observe_ms
        return {"published": self.published, "dropped": self.dropped,
                "publish_ms_median": round(float(np.median(ms)), 2) if ms else None,
                "handover_ms_median": round(float(np.median(obs)), 3) if obs else None,
                "error": self.backend_error}

    def close(self) -> None:
        self.drain()
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=10)
        self.backend.close()
