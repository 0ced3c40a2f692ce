"""The thesis's 2D map: the fused map projected on the floor plane, as an occupancy-style image.

The floor is found from the data: "up" is the mean of the cameras' up axes (-y of the optical frame), and
the floor is the largest plane, among the low points, whose normal is within 20 degrees of it (RANSAC, then
a least-squares refit). Cells are free where floor was seen, occupied where something stands 10 cm to
2 m above it, unknown elsewhere. The metadata records the pixel <-> metre mapping for measurements (the run
writes it as ``floorplan.json`` beside ``floorplan.png``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["FloorFrame", "find_floor", "polygon_area_m2", "render_floorplan"]


F64 = NDArray[np.float64]


@dataclass(frozen=True)
class FloorFrame:
    """Floor plane coordinates: ``origin`` on the floor, ``e1``, ``e2`` in it, ``up`` its normal (world)."""

    origin: tuple[float, float, float]
    e1: tuple[float, float, float]
    e2: tuple[float, float, float]
    up: tuple[float, float, float]
    floor_seen: bool
    support: float  # share of the map points on the floor plane

    def to_floor(self, points: F64) -> F64:
        """Nx3 world points -> Nx3 (x along e1, y along e2, height above the floor)."""
        d = np.asarray(points, np.float64) - np.asarray(self.origin)
        out: F64 = d @ np.stack([self.e1, self.e2, self.up], axis=1)
        return out


def find_floor(points: F64, cam_T_world: F64, rng: np.random.Generator | None = None, iterations: int = 300) -> FloorFrame:
    rng = rng or np.random.default_rng(0)
    up = -np.mean(cam_T_world[:, :3, 1], axis=0)
    up /= np.linalg.norm(up)
    h = points @ up
    low = points[h < np.percentile(h, 25)]
    best_n, best_d, best_count = up, float(np.percentile(h, 1)), 0
    if len(low) >= 3:
        s = rng.integers(0, len(low), (iterations, 3))
        a, b, c = low[s[:, 0]], low[s[:, 1]], low[s[:, 2]]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-9
        n[ok] /= norm[ok, None]
        n *= np.sign(n @ up)[:, None]
        ok &= (n @ up) > np.cos(np.radians(20))
        sub = low[rng.integers(0, len(low), min(len(low), 5000))]
        for k in np.flatnonzero(ok)[:iterations]:
            count = int(np.count_nonzero(np.abs((sub - a[k]) @ n[k]) < 0.02))
            if count > best_count:
                best_count, best_n, best_d = count, n[k], float(a[k] @ n[k])
    on = np.abs(points @ best_n - best_d) < 0.02
    support = float(on.mean())
    seen = support > 0.03 and on.sum() >= 50
    if seen:  # least-squares refit on the inliers
        p = points[on]
        c = p.mean(axis=0)
        n = np.linalg.svd(p - c, full_matrices=False)[2][2]
        n = n * np.sign(n @ up)
        best_n, best_d = n, float(c @ n)
    e1 = np.cross(best_n, [0.0, 0.0, 1.0]) if abs(best_n[2]) < 0.9 else np.cross(best_n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(best_n, e1)
    origin = best_n * best_d
    return FloorFrame(_vec(origin), _vec(e1), _vec(e2), _vec(best_n), bool(seen), support)


def _vec(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def render_floorplan(
    points: F64, cam_positions: F64, frame: FloorFrame, cell_m: float
) -> tuple[NDArray[np.uint8], dict[str, Any]]:
    """The floor plan image (BGR) and its metadata (cell size, origin, the pixel <-> floor mapping, the floor)."""
    fp = frame.to_floor(points)
    cams = frame.to_floor(cam_positions)
    xy = np.concatenate([fp[:, :2], cams[:, :2]])
    lo = xy.min(axis=0) - 0.25
    hi = xy.max(axis=0) + 0.25
    size = np.ceil((hi - lo) / cell_m).astype(int)
    if np.any(size > 6000):
        cell_m = float(np.max(hi - lo) / 6000)
        size = np.ceil((hi - lo) / cell_m).astype(int)
    w, h = int(size[0]), int(size[1])

    def to_px(p: F64) -> NDArray[np.intp]:
        col = ((p[:, 0] - lo[0]) / cell_m).astype(np.intp)
        row = (h - 1 - (p[:, 1] - lo[1]) / cell_m).astype(np.intp)
        return np.stack([np.clip(col, 0, w - 1), np.clip(row, 0, h - 1)], axis=1)

    img = np.full((h, w, 3), 205, np.uint8)
    free = np.abs(fp[:, 2]) < 0.05
    occupied = (fp[:, 2] > 0.10) & (fp[:, 2] < 2.0)
    px = to_px(fp[:, :2])
    img[px[free, 1], px[free, 0]] = 255
    img[px[occupied, 1], px[occupied, 0]] = 0
    path = to_px(cams[:, :2]).astype(np.int32)
    if len(path) > 1:
        cv2.polylines(img, [path.reshape(-1, 1, 2)], False, (0, 0, 220), max(1, int(0.02 / cell_m)), cv2.LINE_AA)
    cv2.circle(img, tuple(int(v) for v in path[0]), max(3, int(0.05 / cell_m)), (0, 160, 0), -1)
    bar_m = 1.0 if (hi - lo).max() > 2.5 else 0.5
    bar = int(bar_m / cell_m)
    x0, y0 = 20, h - 20
    cv2.rectangle(img, (x0 - 6, y0 - 26), (x0 + bar + 6, y0 + 6), (255, 255, 255), -1)
    cv2.line(img, (x0, y0), (x0 + bar, y0), (0, 0, 0), 3)
    cv2.putText(img, f"{bar_m:g} m", (x0, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    meta = {
        "cell_m": cell_m,
        "origin_xy_m": lo.tolist(),
        "height_px": h,
        "width_px": w,
        "pixel_to_floor": "x = origin_x + col * cell_m; y = origin_y + (height_px - 1 - row) * cell_m",
        "floor": asdict(frame),
    }
    return img, meta


def polygon_area_m2(pixels: F64, cell_m: float) -> float:
    """Area of a polygon given in floor-plan pixels (shoelace formula), square metres."""
    p = np.asarray(pixels, dtype=np.float64) * cell_m
    x, y = p[:, 0], p[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
