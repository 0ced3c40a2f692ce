"""Pure geometry on numpy arrays: SE(3), rotations, rigid fits, back-projection.

Every function is vectorized; shapes are stated in the docstrings.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .types import CameraModel, RGBDFrame

__all__ = [
    "apply_depth_model",
    "backproject_depth",
    "correct_disparity",
    "deskew_points",
    "frame_points",
    "kinect_sigma_z",
    "lift_frame_pixels",
    "lift_pixels",
    "normalized_pixels",
    "organized_normals",
    "organized_points",
    "pixel_rays",
    "project_points",
    "quat_xyzw_from_rotation",
    "render_depth",
    "rotation_angle_deg",
    "rotation_from_quat_xyzw",
    "se3",
    "se3_exp",
    "se3_inverse",
    "transform_points",
    "umeyama",
    "voxel_downsample",
    "voxel_keys",
]


def se3(R: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """4x4 transform from a 3x3 rotation and a 3-vector."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def se3_inverse(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a rigid 4x4 transform (exact, no general matrix inverse)."""
    R = T[:3, :3]
    return se3(R.T, -R.T @ T[:3, 3])


def se3_exp(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Transform from a 6-vector (rotation vector, translation), applied as a small left update."""
    xi = np.asarray(xi, dtype=np.float64)
    return se3(Rotation.from_rotvec(xi[:3]).as_matrix(), xi[3:6])


def transform_points(T: NDArray[np.float64], points: NDArray[np.floating]) -> NDArray[np.float64]:
    """Apply a 4x4 transform to Nx3 points."""
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def rotation_from_quat_xyzw(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """3x3 (or Nx3x3) rotation from quaternion(s) ordered x, y, z, w."""
    return Rotation.from_quat(q).as_matrix()


def quat_xyzw_from_rotation(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quaternion(s) x, y, z, w with w >= 0 from a 3x3 (or Nx3x3) rotation."""
    q = Rotation.from_matrix(R).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def rotation_angle_deg(R: NDArray[np.float64]) -> float:
    """Angle of a rotation matrix in degrees (numerically safe near 0 and 180)."""
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec())))


def umeyama(
    src: NDArray[np.floating],
    dst: NDArray[np.floating],
    weights: NDArray[np.floating] | None = None,
    with_scale: bool = False,
) -> NDArray[np.float64]:
    """Closed-form (weighted) least-squares rigid (or similarity) transform ``T`` with ``dst ~ T @ src``.

    src, dst: Nx3 corresponding points (N >= 3, not collinear). Umeyama 1991, with the reflection fix.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama needs two Nx3 arrays of equal shape, got {src.shape} and {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    wsum = w.sum()
    if len(src) < 3 or wsum <= 0:
        raise ValueError("umeyama needs at least 3 points with positive weight")
    w = w / wsum
    mu_s = w @ src
    mu_d = w @ dst
    xs = src - mu_s
    xd = dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    scale = 1.0
    if with_scale:
        var_s = float(w @ np.einsum("ij,ij->i", xs, xs))
        scale = float(np.trace(np.diag(S) @ D) / var_s)
    T = se3(scale * R, mu_d - scale * R @ mu_s)
    return T


@lru_cache(maxsize=16)
def _rays_cached(camera: CameraModel) -> NDArray[np.float32]:
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    if camera.has_distortion:
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, camera.K, np.asarray(camera.distortion, dtype=np.float64))
        rays = und.reshape(camera.height, camera.width, 2)
    else:
        rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy], axis=-1)
    rays = rays.astype(np.float32)
    rays.setflags(write=False)
    return rays


def pixel_rays(camera: CameraModel) -> NDArray[np.float32]:
    """HxWx2 normalized image coordinates (x/z, y/z) of every pixel centre, undistorted; cached per camera."""
    return _rays_cached(camera)


def backproject_depth(
    depth_m: NDArray[np.float32],
    camera: CameraModel,
    stride: int = 1,
    min_depth: float = 0.0,
    max_depth: float = np.inf,
) -> tuple[NDArray[np.float32], NDArray[np.intp]]:
    """Organized depth image (HxW metres) to camera-frame points.

    Returns (Nx3 float32 points of the valid pixels, N flat pixel indices into the full image).
    ``stride`` subsamples rows and columns.
    """
    rays = pixel_rays(camera)
    if stride > 1:
        depth_m = depth_m[::stride, ::stride]
        rays = rays[::stride, ::stride]
    z = depth_m.ravel()
    valid = np.isfinite(z) & (z > min_depth) & (z < max_depth) & (z > 0)
    idx = np.flatnonzero(valid)
    zv = z[idx]
    r = rays.reshape(-1, 2)[idx]
    pts = np.empty((idx.size, 3), dtype=np.float32)
    pts[:, 0] = r[:, 0] * zv
    pts[:, 1] = r[:, 1] * zv
    pts[:, 2] = zv
    if stride > 1:
        w = depth_m.shape[1]
        idx = (idx // w) * stride * camera.width + (idx % w) * stride
    return pts, idx


def project_points(points_cam: NDArray[np.floating[Any]], camera: CameraModel) -> NDArray[np.float64]:
    """Nx2 pixel coordinates (distorted image) of Nx3 camera points in front of the camera (z > 0)."""
    p = np.asarray(points_cam, np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 2))
    dist = np.asarray(camera.distortion, np.float64) if camera.has_distortion else None
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), camera.K, dist)
    return np.asarray(uv.reshape(-1, 2))


def render_depth(points_cam: NDArray[np.floating[Any]], camera: CameraModel) -> NDArray[np.float32]:
    """The HxW depth image (metres, 0 = none) of Nx3 camera points: each projected to its nearest pixel, the
    nearest point first where several land on one (z-buffer)."""
    p = np.asarray(points_cam, np.float64).reshape(-1, 3)
    p = p[p[:, 2] > 1e-6]
    uv = np.rint(project_points(p, camera)).astype(np.intp)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    flat, z = uv[ok, 1] * camera.width + uv[ok, 0], p[ok, 2]
    order = np.lexsort((z, flat))  # by pixel, nearest first
    first = np.ones(len(order), bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    out = np.zeros(camera.width * camera.height, np.float32)
    out[flat[order][first]] = z[order][first]
    return out.reshape(camera.height, camera.width)


def normalized_pixels(uv: NDArray[np.floating[Any]], camera: CameraModel) -> NDArray[np.float64]:
    """Nx2 normalized image coordinates (x/z, y/z) of Nx2 pixel coordinates of the distorted image."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if camera.has_distortion and len(uv):
        return np.asarray(cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.K, np.asarray(camera.distortion)).reshape(-1, 2))
    return np.stack([(uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy], axis=1)


def lift_pixels(
    uv: NDArray[np.float32], depth_m: NDArray[np.float32], camera: CameraModel
) -> NDArray[np.float32]:
    """Lift Nx2 pixel coordinates (distorted image) to Nx3 camera points with the depth at the nearest pixel.

    Rows whose depth is missing are NaN. Undistortion uses the exact (sub-pixel) coordinates.
    """
    n = len(uv)
    out = np.full((n, 3), np.nan, dtype=np.float32)
    if n == 0:
        return out
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    cols = np.clip(np.rint(uv[:, 0]).astype(np.intp), 0, camera.width - 1)
    rows = np.clip(np.rint(uv[:, 1]).astype(np.intp), 0, camera.height - 1)
    z = depth_m[rows, cols].astype(np.float64)
    xy = normalized_pixels(uv, camera)
    ok = np.isfinite(z) & (z > 0)
    out[ok, 0] = xy[ok, 0] * z[ok]
    out[ok, 1] = xy[ok, 1] * z[ok]
    out[ok, 2] = z[ok]
    return out


def deskew_points(
    points: NDArray[np.floating[Any]], rows: NDArray[Any], camera: CameraModel, velocity: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """Undo the depth camera's rolling shutter: Nx3 points read in image ``rows`` moved to where the camera saw
    them at the frame's time (its middle row), under a constant body ``velocity`` (angular, linear; None: not
    known, the points come back as they are, in float64).

    Row r is read ``tau = ((r + 0.5) / H - 0.5) * camera.depth_readout_s`` after the frame's time; the camera
    then is at exp(tau * velocity) from where it was, so a point p it saw is exp(tau * velocity) p in the
    frame's camera (to second order in tau: p + tau a + tau^2 / 2 w x a, a = w x p + v).
    """
    p = np.asarray(points, dtype=np.float64)
    if velocity is None or not camera.depth_readout_s or len(p) == 0:
        return p
    w, v = np.asarray(velocity[:3], np.float64), np.asarray(velocity[3:6], np.float64)
    tau = ((np.asarray(rows, np.float64) + 0.5) / camera.height - 0.5) * camera.depth_readout_s
    a = np.cross(w, p) + v
    return p + tau[:, None] * a + (0.5 * tau**2)[:, None] * np.cross(w, a)


def correct_disparity(depth_m: NDArray[np.float32], camera: CameraModel, gradient: tuple[float, float]) -> NDArray[np.float32]:
    """Depth with a disparity error ``gx x + gy y`` (1/m, at normalized image coordinates x, y) taken out:
    ``1 / (1 / z - gx x - gy y)``; 0 stays 0, and a reading the correction would send beyond infinity too."""
    if not any(gradient):
        return depth_m
    z = np.asarray(depth_m, np.float32)
    valid = z > 0
    inv = np.divide(np.float32(1.0), z, out=np.zeros_like(z), where=valid)
    inv -= _disparity_plane(camera, *gradient)
    return np.divide(np.float32(1.0), inv, out=np.zeros_like(z), where=valid & (inv > 0))


@lru_cache(maxsize=16)
def _disparity_plane(camera: CameraModel, gx: float, gy: float) -> NDArray[np.float32]:
    rays = pixel_rays(camera)
    plane = (gx * rays[..., 0] + gy * rays[..., 1]).astype(np.float32)
    plane.setflags(write=False)
    return plane


def apply_depth_model(frame: RGBDFrame) -> RGBDFrame:
    """The frame with its camera's ``disparity_gradient`` applied to the depth, and its camera's set to zero (the
    depth it now holds needs no more): idempotent, so every consumer of frames can call it."""
    cam = frame.camera
    if not any(cam.disparity_gradient):
        return frame
    depth = correct_disparity(frame.depth_m, cam, cam.disparity_gradient)
    return replace(frame, depth_m=depth, camera=replace(cam, disparity_gradient=(0.0, 0.0)))


def _skewed(frame: RGBDFrame) -> bool:
    """Whether the frame's depth has a rolling shutter to undo (a readout time and a known velocity)."""
    return frame.velocity is not None and bool(frame.camera.depth_readout_s)


def frame_points(
    frame: RGBDFrame, stride: int = 1, min_depth: float = 0.0, max_depth: float = np.inf
) -> tuple[NDArray[np.float32], NDArray[np.intp]]:
    """:func:`backproject_depth` of a frame, its rolling shutter undone where its velocity is known."""
    pts, idx = backproject_depth(frame.depth_m, frame.camera, stride, min_depth, max_depth)
    if not _skewed(frame):
        return pts, idx
    return deskew_points(pts, idx // frame.camera.width, frame.camera, frame.velocity).astype(np.float32), idx


def organized_points(frame: RGBDFrame, stride: int = 1) -> NDArray[np.float32]:
    """The frame's depth as an organized (H/stride)x(W/stride)x3 cloud in its camera frame, NaN where there is
    no reading, its rolling shutter undone where its velocity is known (points move, the grid stays)."""
    rays = pixel_rays(frame.camera)[::stride, ::stride]
    z = frame.depth_m[::stride, ::stride]
    z = np.where(z > 0, z, np.nan).astype(np.float32)
    img = np.concatenate([rays * z[..., None], z[..., None]], axis=2)
    if not _skewed(frame):
        return img
    rows = np.broadcast_to(np.arange(0, frame.camera.height, stride)[:, None], z.shape)
    flat = deskew_points(img.reshape(-1, 3), rows.ravel(), frame.camera, frame.velocity)
    return flat.astype(np.float32).reshape(img.shape)


def lift_frame_pixels(frame: RGBDFrame, uv: NDArray[np.float32]) -> NDArray[np.float32]:
    """:func:`lift_pixels` with the frame's depth, its rolling shutter undone where its velocity is known."""
    pts = lift_pixels(uv, frame.depth_m, frame.camera)
    if not _skewed(frame) or len(pts) == 0:
        return pts
    rows = np.clip(np.rint(np.asarray(uv, np.float64).reshape(-1, 2)[:, 1]), 0, frame.camera.height - 1)
    return deskew_points(pts, rows, frame.camera, frame.velocity).astype(np.float32)


def kinect_sigma_z(z: NDArray[np.floating]) -> NDArray[np.float64]:
    """Axial depth noise standard deviation of a Kinect v1 (Nguyen, Izadi, Lovell 2012), metres."""
    z = np.asarray(z, dtype=np.float64)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def voxel_keys(points: NDArray[np.floating], voxel: float) -> NDArray[np.int64]:
    """One int64 key per point for its voxel (21 bits per axis: +-10 km at 1 cm), comparable across clouds."""
    k = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def voxel_downsample(
    points: NDArray[np.floating], voxel: float, normals: NDArray[np.floating] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Centroid of the points in each occupied voxel (and the renormalized mean normal).

    points: Nx3; returns (Mx3 float64, Mx3 float64 or None). Sort-based, no Python loop.
    """
    pts = np.asarray(points, dtype=np.float64)
    if voxel <= 0 or len(pts) == 0:
        return pts, None if normals is None else np.asarray(normals, dtype=np.float64)
    _, inverse, counts = np.unique(voxel_keys(pts, voxel), return_inverse=True, return_counts=True)
    m = len(counts)
    out = np.empty((m, 3))
    for a in range(3):
        out[:, a] = np.bincount(inverse, weights=pts[:, a], minlength=m) / counts
    if normals is None:
        return out, None
    nrm = np.asarray(normals, dtype=np.float64)
    nout = np.empty((m, 3))
    for a in range(3):
        nout[:, a] = np.bincount(inverse, weights=nrm[:, a], minlength=m)
    nout /= np.maximum(np.linalg.norm(nout, axis=1, keepdims=True), 1e-12)
    return out, nout


def organized_normals(points_img: NDArray[np.float32], max_jump: float = 0.05, window: int = 5) -> NDArray[np.float32]:
    """Normals of an organized HxWx3 camera-frame cloud (NaN where invalid).

    The cloud is first averaged over a ``window`` x ``window`` neighbourhood (normalized box filter over
    the valid pixels, so holes do not bleed in), then normals are the cross product of central
    differences. Normals face the camera. Pixels next to a jump of more than ``max_jump`` (relative to
    depth) or to missing readings are NaN. Cost: a few box filters, no Python loop.
    """
    p = points_img
    valid = np.isfinite(p[..., 2])
    if window > 1:
        w = valid.astype(np.float32)
        filled = np.where(valid[..., None], p, 0).astype(np.float32)
        num = cv2.boxFilter(filled, -1, (window, window), normalize=False, borderType=cv2.BORDER_CONSTANT)
        den = cv2.boxFilter(w, -1, (window, window), normalize=False, borderType=cv2.BORDER_CONSTANT)
        with np.errstate(invalid="ignore", divide="ignore"):
            smooth = num / den[..., None]
        # keep only pixels whose whole window was valid and continuous
        smooth[den < window * window] = np.nan
        zmin = -cv2.erode(np.where(valid, -p[..., 2], -np.inf).astype(np.float32), np.ones((window, window)))
        zmax = cv2.dilate(np.where(valid, p[..., 2], np.inf).astype(np.float32), np.ones((window, window)))
        with np.errstate(invalid="ignore"):
            smooth[(zmax - zmin) > max_jump * p[..., 2]] = np.nan
        p = smooth
    dx = np.full_like(p, np.nan)
    dy = np.full_like(p, np.nan)
    dx[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dy[1:-1, :] = p[2:, :] - p[:-2, :]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=2, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
        z = p[..., 2:3]
        jump = (np.abs(dx[..., 2:3]) > max_jump * z) | (np.abs(dy[..., 2:3]) > max_jump * z)
    n[np.broadcast_to(jump, n.shape)] = np.nan
    flip = np.einsum("ijk,ijk->ij", n, points_img) > 0
    n[flip] *= -1
    return n.astype(np.float32)
