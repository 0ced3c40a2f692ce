"""Pixels and points: back-projection of depth images, projection, and the depth camera's rolling shutter.

A plugin that turns a frame's depth into points uses ``frame_points``, ``organized_points`` or
``lift_frame_pixels``: they undo the rolling shutter with the frame's ``velocity`` where its camera has a
``depth_readout_s``, and are the plain back-projection otherwise.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .types import CameraModel, RGBDFrame

__all__ = [
    "backproject_depth",
    "depth_image",
    "deskew_points",
    "frame_points",
    "lift_color_pixels",
    "lift_frame_pixels",
    "lift_pixels",
    "normalized_pixels",
    "organized_normals",
    "organized_points",
    "pixel_rays",
    "project_points",
    "render_depth",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@lru_cache(maxsize=16)
def _rays_cached(camera: CameraModel) -> F32:
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    if camera.has_distortion:
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, camera.K, np.asarray(camera.distortion, dtype=np.float64))
        rays = np.asarray(und).reshape(camera.height, camera.width, 2)
    else:
        rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy], axis=-1)
    out = rays.astype(np.float32)
    out.setflags(write=False)
    return out


def pixel_rays(camera: CameraModel) -> F32:
    """HxWx2 normalized image coordinates (x/z, y/z) of every pixel centre, undistorted; cached per camera."""
    return _rays_cached(camera)


def backproject_depth(
    depth_m: F32,
    camera: CameraModel,
    stride: int = 1,
    min_depth: float = 0.0,
    max_depth: float = np.inf,
) -> tuple[F32, NDArray[np.intp]]:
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


def project_points(points_cam: NDArray[np.floating[Any]], camera: CameraModel) -> F64:
    """Nx2 pixel coordinates (distorted image) of Nx3 camera points in front of the camera (z > 0)."""
    p = np.asarray(points_cam, np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 2))
    if not camera.has_distortion:  # numpy is some thirty times faster than cv2.projectPoints here, in its order
        x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        return np.stack([camera.fx * x + camera.cx, camera.fy * y + camera.cy], axis=1)
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), camera.K, np.asarray(camera.distortion, np.float64))
    return np.asarray(uv, np.float64).reshape(-1, 2)


def render_depth(points_cam: NDArray[np.floating[Any]], camera: CameraModel) -> F32:
    """The HxW depth image (metres, 0 = none) of Nx3 camera points: each projected to its nearest pixel, the
    nearest point first where several land on one (z-buffer)."""
    p = np.asarray(points_cam, np.float64).reshape(-1, 3)
    p = p[p[:, 2] > 1e-6]
    uv = project_points(p, camera)
    return depth_image(uv[:, 0], uv[:, 1], p[:, 2].astype(np.float32), camera)


def depth_image(u: NDArray[np.floating[Any]], v: NDArray[np.floating[Any]], z: F32, camera: CameraModel) -> F32:
    """The HxW depth image of points at pixel positions (``u``, ``v``) with depths ``z``: each on its nearest pixel,
    the nearest of those on one kept (z-buffer); points off the image, behind the camera or NaN left out."""
    ok = (z > 1e-6) & (u >= -0.5) & (u < camera.width - 0.5) & (v >= -0.5) & (v < camera.height - 0.5)
    col, row = np.rint(u[ok]).astype(np.intp), np.rint(v[ok]).astype(np.intp)
    out = np.full(camera.width * camera.height, np.inf, np.float32)
    np.minimum.at(out, row * camera.width + col, z[ok])  # the nearest point of those on a pixel
    out[np.isinf(out)] = 0.0
    return out.reshape(camera.height, camera.width)


def normalized_pixels(uv: NDArray[np.floating[Any]], camera: CameraModel) -> F64:
    """Nx2 normalized image coordinates (x/z, y/z) of Nx2 pixel coordinates of the distorted image."""
    px = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if camera.has_distortion and len(px):
        und = cv2.undistortPoints(px.reshape(-1, 1, 2), camera.K, np.asarray(camera.distortion))
        return np.asarray(und, np.float64).reshape(-1, 2)
    return np.stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy], axis=1)


def lift_pixels(uv: NDArray[np.floating[Any]], depth_m: F32, camera: CameraModel) -> F32:
    """Lift Nx2 pixel coordinates (distorted image) to Nx3 camera points with the depth at the nearest pixel.

    Rows whose depth is missing are NaN. Undistortion uses the exact (sub-pixel) coordinates.
    """
    n = len(uv)
    out = np.full((n, 3), np.nan, dtype=np.float32)
    if n == 0:
        return out
    px = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    cols = np.clip(np.rint(px[:, 0]).astype(np.intp), 0, camera.width - 1)
    rows = np.clip(np.rint(px[:, 1]).astype(np.intp), 0, camera.height - 1)
    z = depth_m[rows, cols].astype(np.float64)
    xy = normalized_pixels(px, camera)
    ok = np.isfinite(z) & (z > 0)
    out[ok, 0] = xy[ok, 0] * z[ok]
    out[ok, 1] = xy[ok, 1] * z[ok]
    out[ok, 2] = z[ok]
    return out


def deskew_points(
    points: NDArray[np.floating[Any]], rows: NDArray[Any], camera: CameraModel, velocity: F64 | None
) -> F64:
    """Undo the depth camera's rolling shutter: Nx3 points read in image ``rows`` moved to where the camera saw
    them at the frame's time (its middle row), under a constant body ``velocity`` (angular, linear; None: not
    known, the points come back as they are, in float64).

    Row r is read ``tau = ((r + 0.5) / H - 0.5) * camera.depth_readout_s`` after the frame's time; the camera
    then is at exp(tau * velocity) from where it was, so a point p it saw is exp(tau * velocity) p in the
    frame's camera (to second order in tau: p + tau a + tau^2 / 2 w x a, a = w x p + v). Written here: no
    library has a rolling-shutter model for depth images.
    """
    p = np.asarray(points, dtype=np.float64)
    if velocity is None or not camera.depth_readout_s or len(p) == 0:
        return p
    w, v = np.asarray(velocity[:3], np.float64), np.asarray(velocity[3:6], np.float64)
    tau = ((np.asarray(rows, np.float64) + 0.5) / camera.height - 0.5) * camera.depth_readout_s
    wx_t = np.array([[0.0, w[2], -w[1]], [-w[2], 0.0, w[0]], [w[1], -w[0], 0.0]])  # x @ wx_t = w x x (np.cross: slower)
    a = p @ wx_t + v
    out: F64 = p + tau[:, None] * (a + (0.5 * tau)[:, None] * (a @ wx_t))
    return out


def _skewed(frame: RGBDFrame) -> bool:
    """Whether the frame's depth has a rolling shutter to undo (a readout time and a known velocity)."""
    return frame.velocity is not None and bool(frame.camera.depth_readout_s)


def frame_points(
    frame: RGBDFrame, stride: int = 1, min_depth: float = 0.0, max_depth: float = np.inf
) -> tuple[F32, NDArray[np.intp]]:
    """``backproject_depth`` of a frame, its rolling shutter undone where its velocity is known."""
    pts, idx = backproject_depth(frame.depth_m, frame.camera, stride, min_depth, max_depth)
    if not _skewed(frame):
        return pts, idx
    return deskew_points(pts, idx // frame.camera.width, frame.camera, frame.velocity).astype(np.float32), idx


def organized_points(frame: RGBDFrame, stride: int = 1) -> F32:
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


def lift_frame_pixels(frame: RGBDFrame, uv: NDArray[np.floating[Any]]) -> F32:
    """``lift_pixels`` with the frame's depth, its rolling shutter undone where its velocity is known."""
    pts = lift_pixels(uv, frame.depth_m, frame.camera)
    if not _skewed(frame) or len(pts) == 0:
        return pts
    rows = np.clip(np.rint(np.asarray(uv, np.float64).reshape(-1, 2)[:, 1]), 0, frame.camera.height - 1)
    return deskew_points(pts, rows, frame.camera, frame.velocity).astype(np.float32)


def organized_normals(points_img: F32, max_jump: float = 0.05, window: int = 5) -> F32:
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
            smooth = np.asarray(num / den[..., None], np.float32)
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
    out: F32 = n.astype(np.float32)
    return out


def lift_color_pixels(frame: RGBDFrame, uv: NDArray[np.floating[Any]]) -> F32:
    """Nx2 pixels of the colour image (distorted) lifted with the depth where the camera was at the frame's time.

    ``lift_frame_pixels`` takes a pixel for one of the depth image's, read in its row's time; a colour image's
    keypoint is where the colour camera saw a point at the frame's time, so under a rolling shutter the depth image
    is first moved to that time (``frame_points``) and drawn again from the frame's camera (``render_depth``), and
    the pixel's point lies on its own ray. Without a rolling shutter to undo it is ``lift_pixels``."""
    if not _skewed(frame):
        return lift_pixels(uv, frame.depth_m, frame.camera)
    pts, _ = frame_points(frame)
    return lift_pixels(uv, render_depth(pts, frame.camera), frame.camera)
