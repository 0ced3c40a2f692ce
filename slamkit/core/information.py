"""Information matrices of relative-pose estimates, in the convention the pose graph takes them.

Order (rotation x, y, z, translation x, y, z), for a perturbation on the right: ``T_target_source @ exp(xi)``,
in the source frame, the tangent space GTSAM's ``BetweenFactorPose3`` whitens in. A registration reports one
with its result; the pose graph weighs its edge by it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .types import MotionEstimate

__all__ = ["chained_information", "feature_information", "icp_information"]

F64 = NDArray[np.float64]


def icp_information(src: F64, normals: F64 | None, sigma: float) -> F64:
    """Gauss-Newton information of ICP's final correspondences: ``src`` the Nx3 source points (source frame) that
    have a correspondence, ``normals`` the Nx3 target normals at them rotated into the source frame (None for a
    point-to-point metric), ``sigma`` the residual scale (metres; the RMSE, floored at 1 mm)."""
    if len(src) == 0:
        return np.zeros((6, 6))
    if normals is not None:
        # r = n . (T exp(xi) p - q): dr/dw = p x (R^T n), dr/dv = R^T n
        A = np.concatenate([np.cross(src, normals), normals], axis=1)
        H = A.T @ A
    else:
        # r = T exp(xi) p - q: dr/dw = -R [p]x, dr/dv = R, and R drops out of J^T J
        sx = np.zeros((len(src), 3, 3))
        sx[:, 0, 1], sx[:, 0, 2], sx[:, 1, 2] = -src[:, 2], src[:, 1], -src[:, 0]
        sx[:, 1, 0], sx[:, 2, 0], sx[:, 2, 1] = src[:, 2], -src[:, 1], src[:, 0]
        J = np.concatenate([-sx, np.broadcast_to(np.eye(3), (len(src), 3, 3))], axis=2)
        H = np.einsum("nki,nkj->ij", J, J)
    info: F64 = H / max(sigma, 1e-3) ** 2
    return info


def feature_information(estimate: MotionEstimate) -> F64:
    """Information of a feature-only estimate: isotropic, from its inlier count and residual."""
    rmse = float(estimate.rmse) if np.isfinite(estimate.rmse) else 0.01
    sigma_t = max(rmse, 0.003) / np.sqrt(max(estimate.n_inliers, 1))
    sigma_r = sigma_t / 1.5  # about the scene depth, in radians per metre of lever
    return np.diag([sigma_r**-2] * 3 + [sigma_t**-2] * 3)


def chained_information(a: F64, b: F64) -> F64:
    """Information of a relative pose composed from two registrations: their covariances add (first order,
    frames' adjoints neglected: the two registrations share the frame, and are taken at small offsets)."""
    cov = np.linalg.pinv(a, hermitian=True) + np.linalg.pinv(b, hermitian=True)
    return np.asarray(np.linalg.pinv(0.5 * (cov + cov.T), hermitian=True))
