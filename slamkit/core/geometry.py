"""Rigid-body geometry on numpy arrays: SE(3) transforms, rotations, rigid fits, voxel keys.

Every function is vectorized; shapes are stated in the docstrings. Rotations come from SciPy; what is written
here is what neither SciPy nor GTSAM offers on arrays: the weighted Umeyama fit (with scale), voxel keys and a
voxel grid that averages per-point attributes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

__all__ = [
    "interpolate_poses",
    "quat_xyzw_from_rotation",
    "rotation_angle_deg",
    "se3",
    "se3_from_vector",
    "se3_inverse",
    "transform_points",
    "umeyama",
    "voxel_downsample",
    "voxel_keys",
]

F64 = NDArray[np.float64]


def se3(R: NDArray[np.floating], t: NDArray[np.floating]) -> F64:
    """4x4 transform from a 3x3 rotation and a 3-vector."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def se3_inverse(T: F64) -> F64:
    """Inverse of a rigid 4x4 transform (exact, no general matrix inverse)."""
    R = T[:3, :3]
    return se3(R.T, -R.T @ T[:3, 3])


def se3_from_vector(xi: NDArray[np.floating]) -> F64:
    """Transform with rotation vector ``xi[:3]`` and translation ``xi[3:6]`` (the small update of a linearized ICP
    step; not the SE(3) exponential, whose translation would also depend on the rotation)."""
    x = np.asarray(xi, dtype=np.float64)
    return se3(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6])


def transform_points(T: F64, points: NDArray[np.floating]) -> F64:
    """Apply a 4x4 transform to Nx3 points."""
    out: F64 = np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    return out


def quat_xyzw_from_rotation(R: NDArray[np.floating]) -> F64:
    """Quaternion(s) x, y, z, w with w >= 0 from a 3x3 (or Nx3x3) rotation (one sign, so files compare)."""
    q = np.asarray(Rotation.from_matrix(R).as_quat(), np.float64)
    return np.where(q[..., 3:4] < 0, -q, q)


def rotation_angle_deg(R: NDArray[np.floating]) -> float:
    """Angle of a rotation matrix in degrees (numerically safe near 0 and 180)."""
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec())))


def interpolate_poses(t: F64, T: F64, at: NDArray[np.floating]) -> F64:
    """Poses of the trajectory (stamps ``t``, sorted; Nx4x4) at the stamps ``at`` inside its span: positions
    linear, rotations slerped."""
    when = np.atleast_1d(np.asarray(at, np.float64))
    out = np.tile(np.eye(4), (len(when), 1, 1))
    out[:, :3, :3] = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))(when).as_matrix()
    out[:, :3, 3] = np.stack([np.interp(when, t, T[:, i, 3]) for i in range(3)], axis=1)
    return out


def umeyama(
    src: NDArray[np.floating],
    dst: NDArray[np.floating],
    weights: NDArray[np.floating] | None = None,
    with_scale: bool = False,
) -> F64:
    """Closed-form (weighted) least-squares rigid (or similarity) transform ``T`` with ``dst ~ T @ src``.

    src, dst: Nx3 corresponding points (N >= 3, not collinear). Umeyama 1991, with the reflection fix.
    """
    s = np.asarray(src, dtype=np.float64)
    d = np.asarray(dst, dtype=np.float64)
    if s.shape != d.shape or s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"umeyama needs two Nx3 arrays of equal shape, got {s.shape} and {d.shape}")
    w = np.ones(len(s)) if weights is None else np.asarray(weights, dtype=np.float64)
    wsum = w.sum()
    if len(s) < 3 or wsum <= 0:
        raise ValueError("umeyama needs at least 3 points with positive weight")
    w = w / wsum
    mu_s = w @ s
    mu_d = w @ d
    xs = s - mu_s
    xd = d - mu_d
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
    return se3(scale * R, mu_d - scale * R @ mu_s)


def voxel_keys(points: NDArray[np.floating], voxel: float) -> NDArray[np.int64]:
    """One int64 key per point for its voxel (21 bits per axis: +-10 km at 1 cm), comparable across clouds."""
    k = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64) + (1 << 20)
    keys: NDArray[np.int64] = (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]
    return keys


def voxel_downsample(
    points: NDArray[np.floating], voxel: float, normals: NDArray[np.floating] | None = None
) -> tuple[F64, F64 | None]:
    """Centroid of the points in each occupied voxel, and the renormalized mean of their ``normals``.

    points: Nx3; returns (Mx3 float64, Mx3 float64 or None). Sort-based, no Python loop. small-gicp's voxel grid
    is the one to use for points alone; it keeps no per-point attributes, and these normals come from the
    organized depth image, which is better than refitting them on the downsampled cloud.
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
