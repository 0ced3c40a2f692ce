"""The run's surface: frames kept with their anchor to a keyframe, fused by the ``surface`` plugin at the graph's
poses in a thread of its own.

Which frames: every keyframe, and with ``mapping.surface_every`` = n also every n-th frame tracked against a
keyframe (at most ``PER_KEYFRAME`` per keyframe, so that memory grows with the keyframes, which grow with the space
explored, not with time). Each is kept compressed (depth as a lossless PNG of millimetres, colour as JPEG) beside
its anchor (keyframe id, ``T_kf_frame``), so its pose follows its keyframe's.

When: after each graph update (the mapper's thread hands over the poses and returns), the surface's thread fuses
the frames not fused yet; where a loop closure or an adjustment moved a fused frame by more than
``mapping.surface_moved_m``, it fuses every frame again at the new poses (a TSDF cannot take a frame out exactly;
re-fusing from the kept frames is what BundleFusion's de-integration approximates). Updates that arrive while it
works are coalesced: it takes the newest poses next. At the end the surface is fused once more at the final poses,
in the order the frames came, unless every frame was fused at exactly those poses already: the mesh is the same
however the live fusion kept up (the determinism rule of docs/architecture.md).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..contract.kinds import call_plugin
from ..contract.settings import MappingSettings
from ..contract.stages import SurfaceFusion
from ..core.errors import MappingError, SlamkitError
from ..core.logs import in_run_context
from ..core.types import CameraModel, RGBDFrame, SurfaceMesh

__all__ = ["PER_KEYFRAME", "SurfaceBuilder", "canonical"]

F64 = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: frames besides the keyframe itself kept per keyframe (mapping.surface_every)
PER_KEYFRAME = 4
#: a listener (a live view) gets the mesh at most this often: extracting it costs as much as several fusions
MESH_EVERY_S = 2.0
JPEG_QUALITY = 90


@dataclass
class _Kept:
    """A frame kept for the surface: its anchor and its images, compressed once in the surface's thread."""

    index: int
    kf_id: int
    T_kf_frame: F64
    camera: CameraModel
    frame: RGBDFrame | None  # until compressed
    depth_png: bytes = b""
    color_jpeg: bytes = b""

    def compress(self) -> None:
        if self.frame is None:
            return
        depth_mm = np.clip(np.round(np.nan_to_num(self.frame.depth_m, nan=0.0, posinf=0.0) * 1000), 0, 65535)
        self.depth_png = _encode(".png", depth_mm.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        self.color_jpeg = _encode(".jpg", self.frame.color, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        self.frame = None

    def decoded(self) -> RGBDFrame:
        depth_mm = cv2.imdecode(np.frombuffer(self.depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
        color = cv2.imdecode(np.frombuffer(self.color_jpeg, np.uint8), cv2.IMREAD_COLOR)
        if depth_mm is None or color is None:
            raise MappingError(f"the surface could not decompress frame {self.index} it kept")
        depth = (np.asarray(depth_mm, np.float32) / np.float32(1000)).astype(np.float32)
        return RGBDFrame(self.index, 0.0, np.asarray(color, np.uint8), depth, self.camera)

    @property
    def nbytes(self) -> int:
        return len(self.depth_png) + len(self.color_jpeg)


def _encode(ext: str, image: NDArray[Any], params: list[int]) -> bytes:
    ok, buf = cv2.imencode(ext, image, params)
    if not ok:
        raise MappingError(f"the surface could not compress a frame as {ext}")
    return buf.tobytes()


def _moved_m(A: F64, B: F64) -> float:
    """How far pose ``A`` is from ``B``: translation plus rotation angle at one metre of lever."""
    D = np.linalg.inv(A) @ B
    angle = np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0))
    return float(np.linalg.norm(D[:3, 3]) + angle)


def canonical(mesh: SurfaceMesh) -> SurfaceMesh:
    """The same surface in an order of its own: vertices at one position welded into one (marching cubes gives the
    vertex on a block's border once per block; its colour the mean), sorted by position, and triangles each from
    their smallest vertex (the winding kept), sorted, those that welding made degenerate or doubled dropped. A fusion
    whose voxel blocks are allocated by parallel threads lists them in another order each run, and the file must
    not change with that."""
    if not len(mesh.vertices):
        return mesh
    vertices, inverse = np.unique(mesh.vertices, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    color_sum = np.zeros((len(vertices), 3))
    np.add.at(color_sum, inverse, mesh.colors_bgr)
    colors = np.round(color_sum / np.bincount(inverse)[:, None]).astype(np.uint8)
    tri = inverse[mesh.triangles]
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    first = np.argmin(tri, axis=1)
    tri = np.take_along_axis(tri, (first[:, None] + np.arange(3)) % 3, axis=1)
    return SurfaceMesh(vertices, np.unique(tri, axis=0).astype(np.int32), colors)


class SurfaceBuilder:
    """The frames a ``fusion`` plugin fuses and the thread it fuses them in. ``add`` from the tracker's thread,
    ``update`` from the mapper's, ``finish`` at the end of the run; ``close`` ends the thread."""

    def __init__(self, fusion: SurfaceFusion[Any], settings: MappingSettings) -> None:
        self.fusion, self.settings = fusion, settings
        self._kept: list[_Kept] = []
        self._per_kf: dict[int, int] = {}  # keyframe -> frames tracked against it so far
        self._lock = threading.Lock()  # _kept (appended by the tracker's thread)
        self._fused: dict[int, F64] = {}  # position in _kept -> the pose it was fused at
        self._latest: dict[int, F64] | None = None  # poses of the newest update not taken yet
        self._busy = False  # a job is fusing (and takes ``_latest`` before it ends); both under ``_update_lock``
        self._update_lock = threading.Lock()
        self._worker: ThreadPoolExecutor | None = None
        self._job: Future[None] | None = None
        self._failed: BaseException | None = None
        #: called in the surface's thread after each fusion, with the mesh (a live view); none: no mesh is made
        self.listeners: list[Callable[[SurfaceMesh], None]] = []
        self.integrate_ms: list[float] = []
        self.refusions = 0
        self.final_s = 0.0
        self._meshed_at = -MESH_EVERY_S

    # -- the tracker's thread -------------------------------------------------------------------------------
    def add(self, frame: RGBDFrame, kf_id: int, T_kf_frame: F64, keyframe: bool) -> None:
        """A tracked frame (as observed: the depth model and preprocessors applied) anchored to keyframe ``kf_id``;
        kept where it is a keyframe or the ``surface_every``-th frame tracked against one."""
        every = self.settings.surface_every
        if not keyframe:
            n = self._per_kf[kf_id] = self._per_kf.get(kf_id, 0) + 1
            if not every or n % every or n // every > PER_KEYFRAME:
                return
        with self._lock:
            self._kept.append(_Kept(frame.index, kf_id, T_kf_frame.copy(), frame.camera, frame))

    def raise_failed(self) -> None:
        """The surface thread's error, at the frame after it happened."""
        if self._failed is not None:
            exc, self._failed = self._failed, None
            raise MappingError(f"surface: {exc}") from exc

    # -- the mapper's thread --------------------------------------------------------------------------------
    def update(self, poses: dict[int, F64]) -> None:
        """The graph's new poses: the surface's thread fuses what is new (or everything again where frames moved)."""
        with self._update_lock:
            self._latest = poses
            if self._busy:  # the job takes them when it is done with the ones before
                return
            self._busy = True
        if self._worker is None:
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slamkit-surface")
        self._job = self._worker.submit(in_run_context(self._fuse_latest))

    def _take_latest(self) -> dict[int, F64] | None:
        with self._update_lock:
            poses, self._latest = self._latest, None
            self._busy = poses is not None
            return poses

    def _fuse_latest(self) -> None:
        try:
            while (poses := self._take_latest()) is not None:
                self._fuse(poses, final=False)
                if self.listeners and time.monotonic() - self._meshed_at >= MESH_EVERY_S:
                    mesh = call_plugin(self.fusion, "mesh")
                    self._meshed_at = time.monotonic()
                    for listener in self.listeners:
                        listener(mesh)
        except Exception as exc:
            logger.error("the surface failed", exc_info=True)
            self._failed = exc if isinstance(exc, SlamkitError) else MappingError(f"{type(exc).__name__}: {exc}")
            with self._update_lock:
                self._busy = False

    def _fuse(self, poses: dict[int, F64], final: bool) -> None:
        """Fuse the kept frames whose keyframes ``poses`` has: the new ones, or all again where one moved (or,
        ``final``, where any differs from its pose in ``poses`` at all)."""
        with self._lock:
            kept = list(self._kept)
        at = {i: poses[k.kf_id] @ k.T_kf_frame for i, k in enumerate(kept) if k.kf_id in poses}
        limit = self.settings.surface_moved_m
        moved = any(i not in at or (not np.array_equal(T, at[i]) if final else _moved_m(T, at[i]) > limit)
                    for i, T in self._fused.items())
        if moved:
            call_plugin(self.fusion, "reset")
            self._fused = {}
            self.refusions += not final
        for i, T in at.items():
            if i in self._fused:
                continue
            k = kept[i]
            k.compress()
            t0 = time.perf_counter()
            call_plugin(self.fusion, "integrate", k.decoded(), T)
            self.integrate_ms.append((time.perf_counter() - t0) * 1e3)
            self._fused[i] = T

    # -- the end --------------------------------------------------------------------------------------------
    def finish(self, poses: dict[int, F64]) -> SurfaceMesh:
        """The mesh of the kept frames whose keyframes ``poses`` holds, each fused at exactly its final pose there, in
        the order they came."""
        self.wait()
        self.raise_failed()
        t0 = time.perf_counter()
        with self._lock:
            order = [i for i, k in enumerate(self._kept) if k.kf_id in poses]
        if list(self._fused) != order[:len(self._fused)]:  # fused out of the order they came: start again
            call_plugin(self.fusion, "reset")
            self._fused = {}
        self._fuse(poses, final=True)
        mesh = canonical(call_plugin(self.fusion, "mesh"))
        self.final_s = time.perf_counter() - t0
        return mesh

    def wait(self) -> None:
        if self._job is not None:
            self._job.result()
            self._job = None

    def close(self) -> None:
        with self._update_lock:
            self._latest = None
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None

    def summary(self, mesh: SurfaceMesh | None) -> dict[str, Any]:
        with self._lock:
            kept = list(self._kept)
        ms = self.integrate_ms
        return {
            "plugin": type(self.fusion).name,
            "frames": len(kept),
            "keyframes_only": not self.settings.surface_every,
            "integrate_ms": {"median": round(float(np.median(ms)), 2), "max": round(float(np.max(ms)), 2)} if ms else None,
            "refusions": self.refusions,
            "final_s": round(self.final_s, 3),
            "kept_bytes": sum(k.nbytes for k in kept),
            "volume_bytes": int(call_plugin(self.fusion, "nbytes")),
            "triangles": None if mesh is None else len(mesh),
            "vertices": None if mesh is None else len(mesh.vertices),
        }
