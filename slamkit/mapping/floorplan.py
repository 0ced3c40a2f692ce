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

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "FloorFrame", "find_floor", "map_server_yaml", "polygon_area_m2",
           "render_floorplan"]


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
    #: what the plan stands on: "floor", or where no floor was seen the largest level "surface" (a table), or the
    #: "cameras" (their mean up, the plane at the lowest points)
    reference: str = "floor"

    def description(self) -> str:
        return {"floor": "the floor", "surface": "no floor seen: the plan stands on the largest level surface",
                "cameras": "no floor nor level surface seen: up is the cameras' mean up"}[self.reference]

    def to_floor(self, points: F64) -> F64:
        """Nx3 world points -> Nx3 (x along e1, y along e2, height above the floor)."""
        d = np.asarray(points, np.float64) - np.asarray(self.origin)
        out: F64 = d @ np.stack([self.e1, self.e2, self.up], axis=1)
        return out


def _largest_plane(points: F64, up: F64, max_angle_deg: float, rng: np.random.Generator,
                   iterations: int) -> tuple[F64, float, int]:
    """RANSAC: the plane (normal towards ``up``, offset) with the most of ``points`` within 2 cm, among planes whose
    normal is within ``max_angle_deg`` of ``up``; (up, 0, 0) when there is none."""
    best_n, best_d, best_count = up, 0.0, 0
    if len(points) < 3:
        return best_n, best_d, best_count
    s = rng.integers(0, len(points), (iterations, 3))
    a, b, c = points[s[:, 0]], points[s[:, 1]], points[s[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n *= np.sign(n @ up)[:, None]
    ok &= (n @ up) > np.cos(np.radians(max_angle_deg))
    sub = points[rng.integers(0, len(points), min(len(points), 5000))]
    for k in np.flatnonzero(ok)[:iterations]:
        count = int(np.count_nonzero(np.abs((sub - a[k]) @ n[k]) < 0.02))
        if count > best_count:
            best_count, best_n, best_d = count, n[k], float(a[k] @ n[k])
    return best_n, best_d, best_count


def find_floor(points: F64, cam_T_world: F64, rng: np.random.Generator | None = None, iterations: int = 300) -> FloorFrame:
    """The floor: the largest plane among the lowest quarter of the points, level within 20 degrees of the cameras'
    mean up. Where there is none (a desk seen from close by), the plan stands on the largest level surface the
    data has (within 35 degrees, ``reference`` "surface"), and failing that on the cameras' up ("cameras")."""
    rng = rng or np.random.default_rng(0)
    up = -np.mean(cam_T_world[:, :3, 1], axis=0)
    up /= np.linalg.norm(up)
    h = points @ up
    def plane(candidates: F64, max_angle_deg: float) -> tuple[F64, float, NDArray[np.bool_]] | None:
        n, d, count = _largest_plane(candidates, up, max_angle_deg, rng, iterations)
        on = np.abs(points @ n - d) < 0.02
        return (n, d, on) if count and on.mean() > 0.03 and on.sum() >= 50 else None

    found, reference = plane(points[h < np.percentile(h, 25)], 20.0), "floor"
    if found is None:
        found, reference = plane(points, 35.0), "surface"
    if found is None:
        found, reference = (up, float(np.percentile(h, 1)), np.zeros(len(points), bool)), "cameras"
    best_n, best_d, on = found
    seen, support = reference == "floor", float(on.mean())
    if on.sum() >= 3:  # least-squares refit on the inliers
        p = points[on]
        c = p.mean(axis=0)
        n = np.linalg.svd(p - c, full_matrices=False)[2][2]
        n = n * np.sign(n @ up)
        best_n, best_d = n, float(c @ n)
    e1 = np.cross(best_n, [0.0, 0.0, 1.0]) if abs(best_n[2]) < 0.9 else np.cross(best_n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(best_n, e1)
    origin = best_n * best_d
    return FloorFrame(_vec(origin), _vec(e1), _vec(e2), _vec(best_n), bool(seen), support, reference)


def _vec(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


#: occupancy grid values, as ROS map_server reads them (trinary, negate 0): free, occupied, unknown
FREE, OCCUPIED, UNKNOWN = 254, 0, 205
PATH_BGR, START_BGR = (0, 0, 220), (0, 160, 0)


def render_floorplan(
    points: F64, cam_positions: F64, frame: FloorFrame, cell_m: float
) -> tuple[NDArray[np.uint8], dict[str, Any], NDArray[np.uint8]]:
    """The floor plan image (BGR: the grid, the camera path, a legend, a scale bar, and what it stands on where
    that is not the floor), its metadata (cell size, origin, the pixel <-> floor mapping, the floor) and the
    occupancy grid alone (FREE, OCCUPIED, UNKNOWN), the map a robot's navigation stack loads."""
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

    grid = np.full((h, w), UNKNOWN, np.uint8)
    free = np.abs(fp[:, 2]) < 0.05
    occupied = (fp[:, 2] > 0.10) & (fp[:, 2] < 2.0)
    px = to_px(fp[:, :2])
    grid[px[free, 1], px[free, 0]] = FREE
    grid[px[occupied, 1], px[occupied, 0]] = OCCUPIED
    img: NDArray[np.uint8] = np.asarray(cv2.cvtColor(grid, cv2.COLOR_GRAY2BGR), np.uint8)
    img[grid == FREE] = 255  # white on screen; 254 in the grid, as map_server's trinary maps have it
    path = to_px(cams[:, :2]).astype(np.int32)
    if len(path) > 1:
        cv2.polylines(img, [path.reshape(-1, 1, 2)], False, PATH_BGR, max(1, int(0.02 / cell_m)), cv2.LINE_AA)
    cv2.circle(img, tuple(int(v) for v in path[0]), max(3, int(0.05 / cell_m)), START_BGR, -1)
    img = _annotate(img, cell_m, float((hi - lo).max()), frame)
    meta = {
        "cell_m": cell_m,
        "origin_xy_m": lo.tolist(),
        "height_px": h,
        "width_px": w,
        "pixel_to_floor": "x = origin_x + col * cell_m; y = origin_y + (height_px - 1 - row) * cell_m",
        "floor": asdict(frame),
        "stands_on": frame.description(),
    }
    return img, meta, grid


def _annotate(img: NDArray[np.uint8], cell_m: float, extent_m: float, frame: FloorFrame) -> NDArray[np.uint8]:
    """A scale bar on the plan; below it, a band with the legend and, where the plan does not stand on the floor,
    what it stands on (the band keeps the plan's pixels where floorplan.json says they are)."""
    h, w = img.shape[:2]
    bar_m = 1.0 if extent_m > 2.5 else 0.5
    bar = int(bar_m / cell_m)
    x0, y0 = 20, h - 20
    cv2.rectangle(img, (x0 - 6, y0 - 26), (x0 + bar + 6, y0 + 6), (255, 255, 255), -1)
    cv2.line(img, (x0, y0), (x0 + bar, y0), (0, 0, 0), 3)
    cv2.putText(img, f"{bar_m:g} m", (x0, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    lines = [] if frame.reference == "floor" else [frame.description()]
    band_h = 34 + 22 * len(lines)
    band = np.full((band_h, max(w, 560), 3), 255, np.uint8)
    x = 10
    for label, color in (("free", (255,) * 3), ("occupied", (OCCUPIED,) * 3), ("unknown", (UNKNOWN,) * 3)):
        cv2.rectangle(band, (x, 8), (x + 16, 24), color, -1)
        cv2.rectangle(band, (x, 8), (x + 16, 24), (0, 0, 0), 1)
        cv2.putText(band, label, (x + 22, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        x += 40 + 9 * len(label)
    cv2.line(band, (x, 16), (x + 24, 16), PATH_BGR, 2, cv2.LINE_AA)
    cv2.putText(band, "camera path", (x + 30, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    x += 140
    cv2.circle(band, (x + 6, 16), 6, START_BGR, -1)
    cv2.putText(band, "start", (x + 18, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, text in enumerate(lines):
        cv2.putText(band, text, (10, 48 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 200), 1, cv2.LINE_AA)
    if band.shape[1] > w:
        img = np.asarray(cv2.copyMakeBorder(img, 0, 0, 0, band.shape[1] - w, cv2.BORDER_CONSTANT,
                                            value=(255, 255, 255)), np.uint8)
    return np.vstack([img, band])


def map_server_yaml(meta: dict[str, Any], image: str) -> str:
    """The ROS map_server YAML of a plan's grid written as ``image`` (PGM): the map frame is the plan's floor frame
    (x along ``floor.e1``, y along ``floor.e2``, both in floorplan.json), its origin the grid's lower-left corner."""
    x, y = meta["origin_xy_m"]
    return (f"image: {image}\nmode: trinary\nresolution: {meta['cell_m']:.6f}\norigin: [{x:.6f}, {y:.6f}, 0.0]\n"
            "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")


def polygon_area_m2(pixels: F64, cell_m: float) -> float:
    """Area of a polygon given in floor-plan pixels (shoelace formula), square metres."""
    p = np.asarray(pixels, dtype=np.float64) * cell_m
    x, y = p[:, 0], p[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
