"""Keyframe keypoints followed from frame to frame with pyramidal Lucas-Kanade optical flow.

Between keyframes, descriptors need not be computed and matched on every frame: the keyframe's keypoints
(or the ones matched to it) are tracked into each new frame, checked forward-backward, and become that
frame's correspondences to the keyframe. The tracks are thinned to the motion estimate's inliers after each
frame; when too few survive, the tracker falls back to extracting and matching features.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..core.geometry import se3_inverse, transform_points
from ..core.projection import lift_frame_pixels, lift_pixels, project_points
from ..core.sensor import depth_sigma_z
from ..core.types import Features, Matches, RGBDFrame
from .timing import StageTimer

__all__ = ["FlowTracker", "Followed"]

F32 = NDArray[np.float32]


@dataclass
class _Tracks:
    kf_id: int
    gray: NDArray[np.uint8]  # the image the positions refer to
    px: F32  # Nx2 positions in that image
    kf_idx: NDArray[np.int64]  # the keyframe keypoint each track follows


@dataclass(frozen=True)
class Followed:
    """The tracks followed into a new image: their positions there and which survived the forward-backward check."""

    gray: NDArray[np.uint8]
    px: F32
    ok: NDArray[np.bool_]


class FlowTracker:
    """Tracks of one keyframe's keypoints. ``window`` and ``levels`` are the LK window (pixels) and pyramid
    depth (15 px on 3 levels follows about 60 px of motion between frames: 7 degrees at 30 Hz on a Kinect);
    a track survives when tracking it back lands within ``max_fb_px`` of where it started."""

    def __init__(self, min_tracks: int, window: int = 15, levels: int = 3, max_fb_px: float = 1.0,
                 max_tracks: int | None = None) -> None:
        self.min_tracks, self.max_tracks = min_tracks, max_tracks
        self.window, self.levels = (window, window), levels
        self.criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self.max_fb_px = max_fb_px
        self._tracks: _Tracks | None = None

    def following(self, kf_id: int) -> bool:
        return self._tracks is not None and self._tracks.kf_id == kf_id

    def seed(self, kf_id: int, frame: RGBDFrame, px: F32, kf_idx: NDArray[np.int64]) -> None:
        """Start (or restart) tracks of keyframe ``kf_id`` at positions ``px`` of ``frame``."""
        if len(px) < self.min_tracks:
            self._tracks = None
            return
        if self.max_tracks is not None and len(px) > self.max_tracks:  # an even share of them, in their order
            keep = np.linspace(0, len(px) - 1, self.max_tracks).round().astype(np.int64)
            px, kf_idx = np.asarray(px)[keep], np.asarray(kf_idx)[keep]
        self._tracks = _Tracks(kf_id, frame.gray, np.asarray(px, np.float32).reshape(-1, 2),
                               np.asarray(kf_idx, np.int64))

    def seed_projected(self, kf_id: int, frame: RGBDFrame, keyframe: Features, T_kf_cur: NDArray[np.float64]) -> None:
        """Start tracks of keyframe ``kf_id`` where its 3D keypoints project into ``frame`` (at pose
        ``T_kf_cur``), keeping those the frame's own depth sees at that distance (not occluded, not gone)."""
        ok = np.flatnonzero(keyframe.has_depth)
        p = transform_points(se3_inverse(T_kf_cur), keyframe.points_cam[ok].astype(np.float64))
        front = p[:, 2] > 0.1
        ok, p = ok[front], p[front]
        uv = project_points(p, frame.camera)
        z = lift_pixels(uv.astype(np.float32), frame.depth_m, frame.camera)[:, 2]
        seen = _inside(uv, frame) & (np.abs(z - p[:, 2]) < 3 * depth_sigma_z(p[:, 2], frame.camera) + 0.01)  # NaN: no depth there
        self.seed(kf_id, frame, uv[seen].astype(np.float32), ok[seen])

    def restart(self, kf_id: int, frame: RGBDFrame, keyframe: Features | None,
                inliers: tuple[F32, NDArray[np.int64]] | None, T_kf_cur: NDArray[np.float64] | None) -> None:
        """Follow keyframe ``kf_id`` from ``frame`` as registered to it (``T_kf_cur`` None: not registered, the
        tracks end): from the feature ``inliers`` of that registration (pixels, keyframe keypoint indices), or (too
        few of them, or a registration by ICP alone) where the ``keyframe``'s keypoints project at the registered
        pose: blur or little texture can leave few matches while most keypoints are still in view."""
        if T_kf_cur is not None and inliers is not None and len(inliers[1]) >= self.min_tracks:
            self.seed(kf_id, frame, *inliers)
        elif T_kf_cur is not None and keyframe is not None:
            self.seed_projected(kf_id, frame, keyframe, T_kf_cur)
        else:
            self.stop()

    def stop(self) -> None:
        self._tracks = None

    def track(self, frame: RGBDFrame, keyframe: Features) -> tuple[Features, Matches] | None:
        """This frame's correspondences to the keyframe: (features of the tracked points, matches), or None
        when fewer than ``min_tracks`` survive."""
        return self.finish(frame, keyframe, self.follow(frame))

    def follow(self, frame: RGBDFrame, timed: StageTimer | None = None) -> Followed | None:
        """The tracks followed into the frame's image and checked forward-backward, the tracker's state untouched:
        a function of the tracks and the image alone, so it may run in another thread while the frame is prepared
        for ICP (OpenCV's LK releases the GIL); ``finish`` takes it on."""
        t = self._tracks
        if t is None:
            return None
        with (timed or StageTimer())("flow"):
            return self._follow(t, frame.gray)

    def _follow(self, t: _Tracks, gray: NDArray[np.uint8]) -> Followed:
        p0 = t.px.reshape(-1, 1, 2)
        p1, ok1, _ = self._lk(t.gray, gray, p0)
        if p1 is None:
            return Followed(gray, np.zeros((0, 2), np.float32), np.zeros(0, bool))
        back, ok2, _ = self._lk(gray, t.gray, p1)
        fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
        return Followed(gray, p1.reshape(-1, 2), (ok1.ravel() == 1) & (ok2.ravel() == 1) & (fb < self.max_fb_px))

    def finish(self, frame: RGBDFrame, keyframe: Features, followed: Followed | None) -> tuple[Features, Matches] | None:
        """``track``'s second half: the followed tracks lifted with the frame's depth (its rolling shutter undone),
        the survivors kept as the tracks from this frame on."""
        t = self._tracks
        if t is None or followed is None:
            return None
        px = followed.px
        keep = followed.ok & _inside(px, frame)
        pts = lift_frame_pixels(frame, px)
        keep &= np.isfinite(pts[:, 2])
        n = int(keep.sum())
        if n < self.min_tracks:
            self._tracks = None
            return None
        px, pts, kf_idx = px[keep], pts[keep], t.kf_idx[keep]
        self._tracks = _Tracks(t.kf_id, followed.gray, px, kf_idx)
        feats = Features(px, keyframe.descriptors[kf_idx], pts, keyframe.binary)
        return feats, Matches(np.arange(n, dtype=np.int64), kf_idx, np.zeros(n, np.float32))

    def _lk(self, a: NDArray[np.uint8], b: NDArray[np.uint8], pts: NDArray[np.float32]) -> tuple[Any, Any, Any]:
        return cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=self.window, maxLevel=self.levels,
                                        criteria=self.criteria)

    def keep_only(self, kf_idx: NDArray[np.int64]) -> None:
        """Drop the tracks whose keyframe keypoint is not in ``kf_idx`` (the last estimate's outliers)."""
        t = self._tracks
        if t is None:
            return
        keep = np.isin(t.kf_idx, kf_idx)
        if int(keep.sum()) < self.min_tracks:
            self._tracks = None
        else:
            self._tracks = _Tracks(t.kf_id, t.gray, t.px[keep], t.kf_idx[keep])


def _inside(uv: NDArray[np.floating], frame: RGBDFrame) -> NDArray[np.bool_]:
    h, w = frame.depth_m.shape
    inside: NDArray[np.bool_] = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] <= h - 1)
    return inside
