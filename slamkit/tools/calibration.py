"""Calibration: camera intrinsics from checkerboards, depth correction fits, colour-depth registration check.

The thesis found its back-projection scale S and depth offset MinD by trial and error, and saw that S is
better predicted by a higher-degree polynomial of the raw depth. Here those are fits with residuals and a
cross-validated choice of degree, from a measurement table or from RGB-D views of a checkerboard.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..core.errors import DataError
from ..core.text import read_text
from ..core.types import CameraModel, RGBDFrame

__all__ = [
    "Charuco",
    "DepthFit",
    "IntrinsicsResult",
    "board_depth_pairs",
    "board_points",
    "calibrate_intrinsics",
    "edge_alignment_px",
    "fit_depth_correction",
    "kinect_disparity_to_m",
    "render_charuco",
    "render_checkerboard",
]

F64 = NDArray[np.float64]
MIN_VIEWS = 3


def board_points(cols: int, rows: int, square: float) -> NDArray[np.float32]:
    """Inner-corner coordinates (metres) of a cols x rows checkerboard, z = 0, row-major as OpenCV finds them."""
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32) * square
    return np.concatenate([g, np.zeros((len(g), 1), np.float32)], axis=1)


def render_checkerboard(
    camera: CameraModel, T_cam_board: F64, cols: int, rows: int, square: float, background: int = 160
) -> NDArray[np.uint8]:
    """Grey image of a checkerboard with ``cols`` x ``rows`` inner corners seen through ``camera`` (with its
    distortion): every pixel is undistorted, cast onto the board plane and shaded (vectorized)."""
    p_board, inside = _board_hits(camera, T_cam_board)
    i = np.floor(p_board[:, 0] / square + 1.0)
    j = np.floor(p_board[:, 1] / square + 1.0)
    inside &= (i >= 0) & (i <= cols) & (j >= 0) & (j <= rows)
    shade = np.full(len(p_board), background, np.float64)
    shade[inside] = np.where(((i + j) % 2 == 0)[inside], 20.0, 235.0)
    img = cv2.GaussianBlur(shade.reshape(camera.height, camera.width), (0, 0), 0.7)
    return np.clip(img, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Charuco:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square`` metres, markers of ``marker`` metres."""

    squares_x: int
    squares_y: int
    square: float
    marker: float
    dictionary: str = "DICT_4X4_50"

    def board(self) -> Any:
        aruco = cv2.aruco
        if not hasattr(aruco, self.dictionary):
            raise DataError(f"unknown ArUco dictionary {self.dictionary!r} (for example DICT_4X4_50, DICT_5X5_100)")
        d = aruco.getPredefinedDictionary(getattr(aruco, self.dictionary))
        return aruco.CharucoBoard((self.squares_x, self.squares_y), self.square, self.marker, d)


def render_charuco(camera: CameraModel, T_cam_board: F64, spec: Charuco, px_per_m: float = 4000.0) -> NDArray[np.uint8]:
    """Grey image of a ChArUco board seen through ``camera`` (board texture from OpenCV, ray cast per pixel)."""
    w, h = round(spec.squares_x * spec.square * px_per_m), round(spec.squares_y * spec.square * px_per_m)
    texture = spec.board().generateImage((w, h))
    p_board, inside = _board_hits(camera, T_cam_board)
    col = np.floor(p_board[:, 0] * px_per_m).astype(np.intp)
    row = np.floor(p_board[:, 1] * px_per_m).astype(np.intp)
    inside &= (col >= 0) & (col < w) & (row >= 0) & (row < h)
    img = np.full(len(p_board), 160.0)
    img[inside] = texture[row[inside], col[inside]]
    return np.clip(cv2.GaussianBlur(img.reshape(camera.height, camera.width), (0, 0), 0.7), 0, 255).astype(np.uint8)


def _board_hits(camera: CameraModel, T_cam_board: F64) -> tuple[F64, NDArray[np.bool_]]:
    """Board-plane coordinates (metres) of every pixel's ray, and where the ray meets the plane in front."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    dist = np.asarray(camera.distortion, np.float64) if camera.has_distortion else None
    xy = cv2.undistortPoints(pix, camera.K, dist).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    R, t = T_cam_board[:3, :3], T_cam_board[:3, 3]
    n = R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t) / (rays @ n)
    return (rays * s[:, None] - t) @ R, s > 0


@dataclass
class IntrinsicsResult:
    camera: CameraModel
    rms_px: float
    per_image_px: dict[str, float]
    rejected: list[str]
    extrinsics: list[F64] = field(default_factory=list)


def detect_board(gray: NDArray[np.uint8], cols: int, rows: int) -> NDArray[np.float32] | None:
    ok, corners = cv2.findChessboardCorners(gray, (cols, rows), None, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return np.asarray(cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit), np.float32)


def calibrate_intrinsics(
    images: dict[str, NDArray[np.uint8]], cols: int, rows: int, square: float, distortion: bool = True,
    charuco: Charuco | None = None,
) -> IntrinsicsResult:
    """Intrinsics and distortion from named grey images of a checkerboard (``cols`` x ``rows`` inner corners)
    or a ChArUco board (OpenCV ``calibrateCamera``; ChArUco views may show the board partly)."""
    sizes = {name: img.shape[:2] for name, img in images.items()}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{n}: {s[1]}x{s[0]}" for n, s in sizes.items())
        raise DataError(f"images have different sizes ({listing}); calibrate one camera mode at a time")
    found, objs, names, rejected = [], [], [], []
    if charuco is not None:
        board = charuco.board()
        detector = cv2.aruco.CharucoDetector(board)
        all_obj = board.getChessboardCorners()
    for name, img in images.items():
        corners: Any
        if charuco is not None:
            corners, ids, _, _ = detector.detectBoard(img)
            ok = ids is not None and len(ids) >= 6
            obj = all_obj[np.asarray(ids).ravel()] if ok else None
        else:
            corners = detect_board(img, cols, rows)
            ok, obj = corners is not None, board_points(cols, rows, square)
        if ok:
            found.append(np.asarray(corners, np.float32).reshape(-1, 1, 2))
            objs.append(np.asarray(obj, np.float32))
            names.append(name)
        else:
            rejected.append(name)
    if len(found) < MIN_VIEWS:
        what = f"ChArUco {charuco.squares_x}x{charuco.squares_y}" if charuco else f"{cols}x{rows}"
        raise DataError(f"the {what} board was found in {len(found)} of {len(images)} images "
                        f"(not found in: {', '.join(rejected) or 'none'}); need at least {MIN_VIEWS}, "
                        f"so {MIN_VIEWS - len(found)} more view(s) with the whole board visible")
    h, w = next(iter(sizes.values()))
    flags = 0 if distortion else (cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    rms, K, D, rvecs, tvecs = cv2.calibrateCamera(objs, found, (w, h), None, None, flags=flags)
    per_image = {}
    extr = []
    for name, obj, corners, r, t in zip(names, objs, found, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, r, t, K, D)
        diff = proj.reshape(-1, 2) - corners.reshape(-1, 2)
        per_image[name] = float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(r)[0], t.ravel()
        extr.append(T)
    d = tuple(float(x) for x in np.ravel(D)[:5])
    cam = CameraModel(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), d if any(d) else ())
    return IntrinsicsResult(cam, float(rms), per_image, rejected, extr)


@dataclass
class DepthFit:
    """z_true = sum_k coefficients[k] * z_measured**k (lowest order first)."""

    degree: int
    coefficients: list[float]
    rmse_m: float
    cv_rmse_m: float
    thesis_S: float | None = None  # z_true = S * (z_measured + MinD), the thesis's linear model
    thesis_MinD: float | None = None
    candidates: dict[int, float] = field(default_factory=dict)  # degree -> cross-validated RMSE

    def apply(self, z: NDArray[np.floating]) -> NDArray[np.float64]:
        return np.asarray(np.polynomial.polynomial.polyval(np.asarray(z, dtype=np.float64), self.coefficients), np.float64)

    def as_dict(self) -> dict[str, Any]:
        return {"degree": self.degree, "coefficients": self.coefficients, "rmse_m": self.rmse_m,
                "cv_rmse_m": self.cv_rmse_m, "thesis_S": self.thesis_S, "thesis_MinD": self.thesis_MinD,
                "cv_rmse_by_degree": {str(k): v for k, v in self.candidates.items()}}


def fit_depth_correction(measured: F64, true: F64, max_degree: int = 3, folds: int = 5, degree: int | None = None) -> DepthFit:
    """Fit polynomial depth corrections of degree 1..max_degree and pick the degree by k-fold CV."""
    m = np.asarray(measured, dtype=np.float64)
    t = np.asarray(true, dtype=np.float64)
    if m.shape != t.shape or m.ndim != 1:
        raise DataError("measured and true distances must be two lists of the same length")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(t))) or np.any(m <= 0) or np.any(t <= 0):
        raise DataError("distances must be positive numbers")
    distinct = len(np.unique(np.round(m, 4)))
    need = (degree or 1) + 2
    if distinct < need:
        raise DataError(f"measurements at {distinct} distinct distance(s): a degree-{degree or 1} fit with "
                        f"cross-validation needs at least {need}; add {need - distinct} more distances")
    rng = np.random.default_rng(0)
    order = rng.permutation(len(m))
    k = min(folds, len(m))
    cv: dict[int, float] = {}
    for deg in ([degree] if degree else range(1, max_degree + 1)):
        if distinct < deg + 2:
            continue
        errs = []
        for f in range(k):
            test = order[f::k]
            train = np.setdiff1d(order, test)
            c = np.polynomial.polynomial.polyfit(m[train], t[train], deg)
            errs.append(np.polynomial.polynomial.polyval(m[test], c) - t[test])
        cv[deg] = float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))
    best = min(cv, key=lambda d: cv[d] * (1 + 0.02 * d))  # ties go to the simpler model
    c = np.polynomial.polynomial.polyfit(m, t, best)
    rmse = float(np.sqrt(np.mean((np.polynomial.polynomial.polyval(m, c) - t) ** 2)))
    c1 = np.polynomial.polynomial.polyfit(m, t, 1)
    S = float(c1[1])
    return DepthFit(best, [float(x) for x in c], rmse, cv[best], S, float(c1[0] / S) if S else None, cv)


def kinect_disparity_to_m(raw: NDArray[np.integer]) -> NDArray[np.float32]:
    """Kinect v1 raw 11-bit disparity to metres (Burrus' fit: z = 1 / (3.3309495 - 0.0030711 d)); 2047 = none."""
    d = np.asarray(raw, dtype=np.float64)
    with np.errstate(divide="ignore"):
        z = 1.0 / (3.3309495161 - 0.0030711016 * d)
    z[(d >= 2047) | (z <= 0) | ~np.isfinite(z)] = 0.0
    return z.astype(np.float32)


def edge_alignment_px(
    gray: NDArray[np.uint8], depth_m: NDArray[np.float32], jump_m: float = 0.05, search_px: int = 8
) -> tuple[float, int, tuple[int, int]]:
    """How far depth edges sit from the colour edges they should coincide with, in pixels.

    Depth edges are jumps larger than ``jump_m`` (relative to depth) between two valid readings; colour edges
    are Canny edges. The shift (dx, dy) within +-``search_px`` that best overlays the depth edges on the colour
    edges is the registration error (texture edges only add a flat background to the overlap, object borders
    make the peak). Returns (its length in pixels, the number of depth edge pixels, (dx, dy)).
    """
    z = depth_m.astype(np.float32)
    valid = z > 0
    dz = np.zeros_like(z)
    both_x = valid[:, 1:] & valid[:, :-1]  # jumps between two readings; holes are not edges
    both_y = valid[1:, :] & valid[:-1, :]
    dz[:, 1:] = np.where(both_x, np.abs(np.diff(z, axis=1)), 0)
    dz[1:, :] = np.maximum(dz[1:, :], np.where(both_y, np.abs(np.diff(z, axis=0)), 0))
    edges_d = (dz > jump_m * np.maximum(z, 0.3)) & valid
    edges_c = cv2.Canny(cv2.GaussianBlur(gray, (5, 5), 1.2), 40, 120)
    if edges_d.sum() < 20 or np.count_nonzero(edges_c) < 20:
        raise DataError("too few depth or colour edges to measure registration (need a scene with object borders)")
    target = cv2.dilate(edges_c, np.ones((3, 3), np.uint8)).astype(np.float32) / 255.0
    ys, xs = np.nonzero(edges_d)
    h, w = z.shape
    best, best_shift = -1.0, (0, 0)
    for dy in range(-search_px, search_px + 1):
        for dx in range(-search_px, search_px + 1):
            yy, xx = ys + dy, xs + dx
            ok = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
            score = float(target[yy[ok], xx[ok]].sum()) / max(int(ok.sum()), 1)
            if score > best + 1e-9 or (abs(score - best) <= 1e-9 and dx * dx + dy * dy < sum(v * v for v in best_shift)):
                best, best_shift = score, (dx, dy)
    return float(np.hypot(*best_shift)), int(edges_d.sum()), best_shift


def load_table(path: Path) -> tuple[F64, F64]:
    """Two columns ``measured true`` (metres; comma or space separated, # comments, optional header)."""
    rows: list[list[float]] = []
    for no, line in enumerate(read_text(path, "measurement table").splitlines(), 1):
        s = line.split("#")[0].strip()
        if not s:
            continue
        parts = s.replace(",", " ").split()
        try:
            vals = [float(p) for p in parts[:2]]
        except ValueError:
            if not rows and no <= 2:
                continue  # a header line
            raise DataError(f"{path}:{no}: not a number in {s!r}") from None
        if len(vals) < 2:
            raise DataError(f"{path}:{no}: expected two columns 'measured true'")
        if vals[0] <= 0 or vals[1] <= 0:
            raise DataError(f"{path}:{no}: distances must be positive, got {s!r}")
        rows.append(vals)
    if not rows:
        raise DataError(f"{path}: no measurements")
    a = np.asarray(rows)
    return a[:, 0], a[:, 1]


def board_depth_pairs(frames: Iterable[RGBDFrame], cols: int, rows: int, square: float) -> tuple[F64, F64]:
    """(measured, true) depth at a checkerboard's inner corners over ``frames`` (depth model applied), the true
    depth from the board's pose (solvePnP)."""
    obj = board_points(cols, rows, square)
    measured: list[float] = []
    true: list[float] = []
    for f in frames:
        corners = detect_board(f.gray, cols, rows)
        if corners is None:
            continue
        cam = f.camera
        dist = np.asarray(cam.distortion) if cam.has_distortion else None
        ok, rvec, tvec = cv2.solvePnP(obj, corners, cam.K, dist)
        if not ok:
            continue
        p = (cv2.Rodrigues(rvec)[0] @ obj.T.astype(np.float64) + tvec).T
        uv = np.rint(corners.reshape(-1, 2)).astype(int)
        z = f.depth_m[uv[:, 1], uv[:, 0]]
        good = z > 0
        measured += [float(v) for v in z[good]]
        true += [float(v) for v in p[good, 2]]
    if not measured:
        raise DataError(f"no {cols}x{rows} board found with depth at its corners")
    return np.asarray(measured, np.float64), np.asarray(true, np.float64)
