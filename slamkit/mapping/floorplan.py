"""The thesis's 2D map: the fused map projected on the floor plane, as an occupancy-style image.

The floor is found from the data: "up" is the normal most level surfaces below the cameras agree on (the points'
normals, among those within 60 degrees of the cameras' up: a hand-held camera's own up is tilted by its pitch),
and the floor is the lowest plane facing it that holds enough of the points, lies well below the cameras and has
next to nothing under it (``find_floor``). A cell is occupied where something stands 10 cm to 2 m above it (a
robot's body: the band), free where a keyframe's depth rays passed over it within the band or reached its floor,
and unknown elsewhere: the 2D projection of a 3D occupancy map (octomap_server's projected map), cast from the
keyframes' shares of the map (``Ray``). The metadata records the pixel <-> metre mapping for measurements (the run
writes it as ``floorplan.json`` beside ``floorplan.png``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transform_points

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "FloorFrame", "Ray", "find_floor", "map_server_yaml", "polygon_area_m2",
           "render_floorplan"]


F64 = NDArray[np.float64]
#: what one keyframe saw: its pose T_world_kf and the points of its depth in its camera frame
Ray = tuple[F64, NDArray[np.floating[Any]]]
#: heights above the floor that the plan is about: something there is an obstacle, nothing there is free space
BAND_M = (0.10, 2.0)
#: a point this close to the floor is floor
FLOOR_M = 0.05
#: rays cast per keyframe (an even share of its points: the plan's cost does not grow with the map's density) ...
RAYS_PER_KEYFRAME = 1500
#: ... each stopped this many cells short of what it hit (that cell is the obstacle's)
STOP_CELLS = 2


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
    #: how far the plane lies below the cameras' median height, and how far its own fit is from the level surfaces'
    #: normal (where that is above 5 degrees, the plane is laid along the level surfaces' normal instead)
    below_cameras_m: float = 0.0
    tilt_deg: float = 0.0

    def summary(self) -> dict[str, Any]:
        """What stats.json records of it."""
        return {"seen": self.floor_seen, "support": round(self.support, 3), "reference": self.reference,
                "below_cameras_m": self.below_cameras_m, "tilt_deg": self.tilt_deg}

    def description(self) -> str:
        return {"floor": "the floor", "surface": "no floor seen: the plan stands on the largest level surface",
                "cameras": "no floor nor level surface seen: up is the cameras' mean up"}[self.reference]

    def line(self) -> str:
        """What the plan stands on and the evidence for it, for the console."""
        if self.reference == "cameras":
            return self.description()
        what = "the floor" if self.reference == "floor" else "the largest level surface (no floor seen)"
        return (f"stands on {what}: {self.support:.0%} of the map's points, {self.below_cameras_m:.2f} m below the "
                f"cameras, {self.tilt_deg:.1f} deg from the level surfaces' normal")

    def to_floor(self, points: F64) -> F64:
        """Nx3 world points -> Nx3 (x along e1, y along e2, height above the floor)."""
        d = np.asarray(points, np.float64) - np.asarray(self.origin)
        out: F64 = d @ np.stack([self.e1, self.e2, self.up], axis=1)
        return out


def point_normals(points: F64, k: int = 10) -> tuple[F64, F64]:
    """Per point, the normal of its ``k`` nearest neighbours' plane and how planar they are (the smallest over the
    summed eigenvalues of their covariance: 0 on a plane, 1/3 in a blob)."""
    from scipy.spatial import cKDTree

    k = min(k, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    w, v = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb) / k)
    curvature: F64 = w[:, 0] / np.maximum(w.sum(axis=1), 1e-12)
    normals: F64 = v[:, :, 0]
    return normals, curvature


def level_up(points: F64, normals: F64, cam_positions: F64, cams_up: F64, rng: np.random.Generator,
             max_angle_deg: float = 60.0, within_deg: float = 5.0) -> tuple[F64, int]:
    """The direction the most planar surfaces below the cameras face, among directions within ``max_angle_deg`` of
    the cameras' up: the level surfaces' normal (floor and desk tops agree on it; a hand-held camera's own up is
    tilted by its pitch), and how many normals agree with it within ``within_deg``; (cams_up, 0) where none does.

    A surface votes only for a direction along which it lies below the cameras: a level surface a camera sees lies
    below it, while a wall facing a camera pitched 40 degrees down has a normal (its sign turned towards the
    cameras' up) only 50 degrees from their up, along which the wall lies beyond the cameras."""
    n = normals * np.sign(normals @ cams_up)[:, None]  # (a PCA normal's sign is arbitrary)
    near = n @ cams_up > np.cos(np.radians(max_angle_deg))
    n, p = n[near], points[near]
    if len(n) < 50:
        return cams_up, 0
    cos = np.cos(np.radians(within_deg))

    def votes(u: F64) -> NDArray[np.bool_]:
        """Per normal (rows of ``u``: directions), whether it agrees with the direction and lies below the cameras."""
        below = p @ u.T < np.median(cam_positions @ u.T, axis=0)
        out: NDArray[np.bool_] = ((n @ u.T) > cos) & below
        return out

    cand = n[rng.choice(len(n), min(300, len(n)), replace=False)]
    best = cand[int(np.argmax(votes(cand).sum(axis=0)))]
    for _ in range(3):  # refined: the mean of the normals that vote for it
        agree = n[votes(best[None])[:, 0]]
        if not len(agree):
            break
        best = agree.mean(axis=0) / np.linalg.norm(agree.mean(axis=0))
    return best, int(votes(best[None]).sum())


def find_floor(points: F64, cam_T_world: F64, rng: np.random.Generator | None = None) -> FloorFrame:
    """The floor, or what the plan stands on where there is none.

    Up is the level surfaces' normal (``level_up``), not the cameras' up. The floor is the lowest level plane (points
    facing up within 8 degrees, within 2 cm of one height) that holds at least 3 % of the points, lies at least
    ``FLOOR_BELOW_CAMERAS_M`` below the cameras' median height (a camera is carried above the floor) and has next to
    nothing below it (``FLOOR_MAX_BELOW`` of the points more than 10 cm under it: a desk top has its legs, the chairs
    and the floor seen at a slant under it). Where there is none, the plan stands on the level plane with the most points
    (``reference`` "surface"), and failing that on the cameras' up ("cameras")."""
    rng = rng or np.random.default_rng(0)
    cams_up = -np.mean(cam_T_world[:, :3, 1], axis=0)
    cams_up /= np.linalg.norm(cams_up)
    sub = points[rng.choice(len(points), MAX_POINTS, replace=False)] if len(points) > MAX_POINTS else points
    normals, curvature = point_normals(sub) if len(sub) >= 20 else (np.zeros((0, 3)), np.zeros(0))
    planar = curvature < 0.02
    up, agreeing = level_up(sub[planar], normals[planar], cam_T_world[:, :3, 3], cams_up, rng)
    h_all = points @ up
    level = planar & (np.abs(normals @ up) > np.cos(np.radians(8.0)))
    # (height, share of all points within 2 cm of it), lowest first; none where no level surface agreed on up
    shares = [(h0, float(np.mean(np.abs(h_all - h0) < 0.02))) for h0 in _peaks(np.sort(sub[level] @ up))] if agreeing else []
    planes = [(h0, share) for h0, share in shares if share >= 0.03]
    cams_h = float(np.median(cam_T_world[:, :3, 3] @ up))
    floor = next(((h0, share) for h0, share in planes if h0 <= cams_h - FLOOR_BELOW_CAMERAS_M
                  and np.mean(h_all < h0 - 0.10) < FLOOR_MAX_BELOW), None)
    if floor is not None:
        h0, share, reference = *floor, "floor"
    elif planes:
        (h0, share), reference = max(planes, key=lambda p: p[1]), "surface"
    else:
        return _frame(up, float(np.percentile(h_all, 1)), "cameras", 0.0, 0.0, 0.0)
    on = np.abs(h_all - h0) < 0.02
    n, d = _refit(points[on], up)
    tilt = float(np.degrees(np.arccos(np.clip(n @ up, -1.0, 1.0))))
    if tilt > 5.0:  # the plane's own fit disagrees with the level surfaces: trust them
        n, d = up, float(np.median(h_all[on]))
    return _frame(n, d, reference, share, cams_h - d, tilt)


#: points the floor's search looks at (evenly chosen): normals of more cost more and tell no more
MAX_POINTS = 40000
#: a floor lies at least this far below the cameras' median height
FLOOR_BELOW_CAMERAS_M = 0.5
#: at most this share of the points lies more than 10 cm below a floor (noise, a step down)
FLOOR_MAX_BELOW = 0.02


def _peaks(heights: F64, bin_m: float = 0.02) -> list[float]:
    """Heights where level points gather (local maxima of their histogram, of at least 20 points), lowest first."""
    if len(heights) < 20:
        return []
    edges = np.arange(heights[0], heights[-1] + 2 * bin_m, bin_m)
    count, _ = np.histogram(heights, edges)
    padded = np.concatenate([[0], count, [0]])
    peak = (count >= 20) & (count >= padded[:-2]) & (count > padded[2:])
    return [float((edges[i] + edges[i + 1]) / 2) for i in np.flatnonzero(peak)]


def _refit(p: F64, up: F64) -> tuple[F64, float]:
    c = p.mean(axis=0)
    n = np.linalg.svd(p - c, full_matrices=False)[2][2]
    n = n * np.sign(n @ up)
    return n, float(c @ n)


def _frame(n: F64, d: float, reference: str, support: float, below_m: float, tilt_deg: float) -> FloorFrame:
    e1 = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return FloorFrame(_vec(n * d), _vec(e1), _vec(e2), _vec(n), reference == "floor", support, reference,
                      round(below_m, 3), round(tilt_deg, 2))


def _vec(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


#: occupancy grid values, as ROS map_server reads them (trinary, negate 0): free, occupied, unknown
FREE, OCCUPIED, UNKNOWN = 254, 0, 205
PATH_BGR, START_BGR = (0, 0, 220), (0, 160, 0)


def render_floorplan(
    points: F64, cam_positions: F64, frame: FloorFrame, cell_m: float, rays: Sequence[Ray] = ()
) -> tuple[NDArray[np.uint8], dict[str, Any], NDArray[np.uint8]]:
    """The floor plan image (BGR: the grid, the camera path, a legend, a scale bar, and what it stands on where
    that is not the floor), its metadata (cell size, origin, the pixel <-> floor mapping, the floor, the cells of
    each kind) and the occupancy grid alone (FREE, OCCUPIED, UNKNOWN), the map a robot's navigation stack loads.
    Free space is what the keyframes' ``rays`` passed over; without them, only where the floor was seen."""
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
    free = np.abs(fp[:, 2]) < FLOOR_M
    occupied = (fp[:, 2] > BAND_M[0]) & (fp[:, 2] < BAND_M[1])
    px = to_px(fp[:, :2])
    grid[px[free, 1], px[free, 0]] = FREE
    for passed in _passed_over(rays, frame, cell_m):
        cells = to_px(passed)
        grid[cells[:, 1], cells[:, 0]] = FREE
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
        "free_space": "depth rays of the keyframes" if rays else "where the floor was seen",
        "cells": {"free": int((grid == FREE).sum()), "occupied": int((grid == OCCUPIED).sum()),
                  "unknown": int((grid == UNKNOWN).sum())},
    }
    return img, meta, grid


def _passed_over(rays: Sequence[Ray], frame: FloorFrame, cell_m: float) -> Iterator[F64]:
    """Per keyframe, the floor coordinates (x, y) its rays passed over within the band, and those of the floor its
    rays reached: each ray from the camera to a point, sampled every cell, stopped STOP_CELLS short of it."""
    step_m = cell_m
    for T_world_kf, cloud in rays:
        ends = frame.to_floor(transform_points(T_world_kf, cloud[:: max(1, len(cloud) // RAYS_PER_KEYFRAME)]))
        if not len(ends):
            continue
        o = frame.to_floor(np.asarray(T_world_kf)[None, :3, 3])[0]
        d = ends - o
        length = np.linalg.norm(d, axis=1)
        usable = length - STOP_CELLS * cell_m
        s = np.arange(0.0, max(float(usable.max()), 0.0) + step_m, step_m)
        t = s[None, :] / np.maximum(length, 1e-9)[:, None]  # (rays, samples)
        z = o[2] + t * d[:, 2:3]
        inside = (s[None, :] <= usable[:, None]) & (z > BAND_M[0]) & (z < BAND_M[1])
        rows, cols = np.nonzero(inside)
        yield np.concatenate([o[:2] + t[rows, cols, None] * d[rows, :2], ends[np.abs(ends[:, 2]) < FLOOR_M, :2]])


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
