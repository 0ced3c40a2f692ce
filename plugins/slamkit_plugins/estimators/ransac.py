"""Outlier rejection and initial motion from feature matches: 3D-3D RANSAC, the thesis's homography
route, and PnP RANSAC. Each returns the inlier set and a confidence; too few inliers is a failure."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import (
    Features,
    Matches,
    MotionEstimate,
    MotionEstimator,
    PluginConfig,
    PluginRegistry,
    RGBDFrame,
    depth_sigma_z,
    hookimpl,
    se3,
    se3_inverse,
    umeyama,
)

F64 = NDArray[np.float64]


def _lifted_pairs(query: Features, train: Features, matches: Matches) -> tuple[F64, F64, NDArray[np.bool_]]:
    q = query.points_cam[matches.query_idx].astype(np.float64)
    t = train.points_cam[matches.train_idx].astype(np.float64)
    ok = np.asarray(np.isfinite(q).all(axis=1) & np.isfinite(t).all(axis=1), bool)
    return q, t, ok


def batch_kabsch(src: F64, dst: F64) -> F64:
    """Rigid fits of M minimal samples at once: src, dst are Mx3x3 (sample, point, xyz); returns Mx4x4."""
    mu_s = src.mean(axis=1, keepdims=True)
    mu_d = dst.mean(axis=1, keepdims=True)
    H = np.einsum("mki,mkj->mij", dst - mu_d, src - mu_s)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[:, 2, 2] = d
    R = U @ D @ Vt
    t = mu_d[:, 0] - np.einsum("mij,mj->mi", R, mu_s[:, 0])
    T = np.broadcast_to(np.eye(4), (len(src), 4, 4)).copy()
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    out: F64 = T
    return out


class Ransac3dConfig(PluginConfig):
    threshold_m: float = Field(0.01, gt=0, description="inlier distance floor (metres)")
    sigma_factor: float = Field(3.0, ge=0, description="add this many depth sigmas (the camera's depth noise) at each point's depth")
    max_iterations: int = Field(1000, ge=1, description="hypotheses at most (fewer once the confidence is reached)")
    confidence: float = Field(0.999, gt=0, lt=1, description="stop when an outlier-free sample was drawn with this probability")
    batch: int = Field(32, ge=1, description="hypotheses scored at once (vectorized; adaptive stopping between batches)")
    min_inliers: int = Field(10, ge=3, description="fewer inliers: no estimate")
    seed: int = Field(0, description="random seed of the samples (the same seed, the same estimate)")


class Ransac3d(MotionEstimator[Ransac3dConfig]):
    """3D-3D RANSAC on depth-lifted matches with a closed-form rigid fit (Umeyama), depth-aware threshold."""

    name = "ransac_3d"

    def estimate(self, query: Features, train: Features, matches: Matches, frame: RGBDFrame) -> MotionEstimate:
        c = self.config
        n = len(matches)
        q, t, ok = _lifted_pairs(query, train, matches)
        idx = np.flatnonzero(ok)
        if len(idx) < max(c.min_inliers, 3):
            return MotionEstimate.failed(f"{len(idx)} matches with depth (< {max(c.min_inliers, 3)})", n)
        q, t = q[idx], t[idx]
        sigma = np.sqrt(depth_sigma_z(q[:, 2], frame.camera) ** 2 + depth_sigma_z(t[:, 2], frame.camera) ** 2)  # one camera
        thr2 = c.threshold_m**2 + (c.sigma_factor * sigma) ** 2
        thr = np.sqrt(thr2)
        rng = np.random.default_rng(c.seed)
        best = np.zeros(len(q), bool)
        needed, done = c.max_iterations, 0
        while done < min(needed, c.max_iterations):
            m = min(c.batch, c.max_iterations - done)
            samples = np.argsort(rng.random((m, len(q))), axis=1)[:, :3] if len(q) < 64 else rng.integers(0, len(q), (m, 3))
            Ts = batch_kabsch(q[samples], t[samples])
            # residuals of every point under every hypothesis, as a batched matmul (numpy's einsum takes a slow
            # generic loop for this contraction: several times the cost), compared squared
            d = q @ Ts[:, :3, :3].transpose(0, 2, 1) + Ts[:, None, :3, 3] - t
            inl = np.einsum("mni,mni->mn", d, d) < thr2
            counts = inl.sum(axis=1)
            k = int(np.argmax(counts))
            if counts[k] > best.sum():
                best = inl[k]
                w = best.mean()
                needed = int(np.ceil(np.log(1 - c.confidence) / np.log(max(1 - w**3, 1e-12))))
            done += m
        if best.sum() < c.min_inliers:
            return MotionEstimate.failed(f"RANSAC found {int(best.sum())} inliers (< {c.min_inliers})", n)
        T = umeyama(q[best], t[best])
        for _ in range(2):  # re-estimate with the consensus of the refined model
            res = np.linalg.norm(q @ T[:3, :3].T + T[:3, 3] - t, axis=1)
            inl = res < thr
            if inl.sum() < 3:
                break
            best = inl
            T = umeyama(q[best], t[best])
        res = np.linalg.norm(q[best] @ T[:3, :3].T + T[:3, 3] - t[best], axis=1)
        inliers = np.zeros(n, bool)
        inliers[idx[best]] = True
        return MotionEstimate(True, T, inliers, float(best.mean()), float(np.sqrt(np.mean(res**2))))


METHODS = {
    "ransac": cv2.RANSAC,
    "lmeds": cv2.LMEDS,
    "rho": cv2.RHO,
    **{name.lower(): getattr(cv2, name) for name in ("USAC_DEFAULT", "USAC_MAGSAC", "USAC_ACCURATE", "USAC_PROSAC") if hasattr(cv2, name)},
}


class HomographyConfig(PluginConfig):
    method: Literal["ransac", "lmeds", "rho", "usac_default", "usac_magsac", "usac_accurate", "usac_prosac"] = Field(
        "usac_magsac", description="OpenCV's robust method for the homography")
    reprojection_px: float = Field(3.0, gt=0, description="inlier distance in the image (pixels)")
    confidence: float = Field(0.995, gt=0, lt=1, description="stop when an outlier-free sample was drawn with this probability")
    max_iterations: int = Field(2000, ge=1, description="hypotheses at most")
    max_residual_m: float = Field(0.05, gt=0, description="after the rigid fit, drop pairs further apart and refit")
    min_inliers: int = Field(10, ge=3, description="fewer inliers: no estimate")


class HomographyRansac(MotionEstimator[HomographyConfig]):
    """The thesis's 2D route: homography RANSAC (OpenCV, USAC variants) rejects matches, then a rigid fit."""

    name = "homography_ransac"

    def estimate(self, query: Features, train: Features, matches: Matches, frame: RGBDFrame) -> MotionEstimate:
        c = self.config
        n = len(matches)
        if n < max(c.min_inliers, 4):
            return MotionEstimate.failed(f"{n} matches (< {max(c.min_inliers, 4)})", n)
        a = query.keypoints_px[matches.query_idx].astype(np.float64)
        b = train.keypoints_px[matches.train_idx].astype(np.float64)
        H, mask = cv2.findHomography(a, b, METHODS[c.method], c.reprojection_px, maxIters=c.max_iterations, confidence=c.confidence)
        if H is None or mask is None:
            return MotionEstimate.failed("homography RANSAC found no model", n)
        inl = mask.ravel().astype(bool)
        q, t, ok = _lifted_pairs(query, train, matches)
        inl &= ok
        if inl.sum() < c.min_inliers:
            return MotionEstimate.failed(f"{int(inl.sum())} homography inliers with depth (< {c.min_inliers})", n)
        T = umeyama(q[inl], t[inl])
        res = np.full(n, np.inf)
        res[ok] = np.linalg.norm(q[ok] @ T[:3, :3].T + T[:3, 3] - t[ok], axis=1)
        inl &= res < c.max_residual_m
        if inl.sum() < c.min_inliers:
            return MotionEstimate.failed(f"{int(inl.sum())} inliers agree in 3D (< {c.min_inliers})", n)
        T = umeyama(q[inl], t[inl])
        rmse = float(np.sqrt(np.mean(np.linalg.norm(q[inl] @ T[:3, :3].T + T[:3, 3] - t[inl], axis=1) ** 2)))
        return MotionEstimate(True, T, inl, float(inl.mean()), rmse)


class PnpConfig(PluginConfig):
    reprojection_px: float = Field(3.0, gt=0, description="inlier distance in the image (pixels)")
    confidence: float = Field(0.999, gt=0, lt=1, description="stop when an outlier-free sample was drawn with this probability")
    max_iterations: int = Field(300, ge=1, description="hypotheses at most")
    solver: Literal["iterative", "sqpnp", "epnp", "ap3p"] = Field("sqpnp", description="OpenCV's PnP solver for each sample")
    refine: bool = Field(True, description="Levenberg-Marquardt refinement on the inliers")
    min_inliers: int = Field(10, ge=4, description="fewer inliers: no estimate")


class PnpRansac(MotionEstimator[PnpConfig]):
    """3D-2D PnP RANSAC: reference-frame 3D points against current-frame keypoints."""

    name = "pnp_ransac"
    _FLAGS = {"iterative": cv2.SOLVEPNP_ITERATIVE, "sqpnp": cv2.SOLVEPNP_SQPNP, "epnp": cv2.SOLVEPNP_EPNP, "ap3p": cv2.SOLVEPNP_AP3P}

    def estimate(self, query: Features, train: Features, matches: Matches, frame: RGBDFrame) -> MotionEstimate:
        c = self.config
        n = len(matches)
        obj = train.points_cam[matches.train_idx].astype(np.float64)
        img = query.keypoints_px[matches.query_idx].astype(np.float64)
        ok = np.isfinite(obj).all(axis=1)
        idx = np.flatnonzero(ok)
        if len(idx) < c.min_inliers:
            return MotionEstimate.failed(f"{len(idx)} matches with reference depth (< {c.min_inliers})", n)
        cam = frame.camera
        dist = np.asarray(cam.distortion, np.float64) if cam.has_distortion else None
        found, rvec, tvec, inl = cv2.solvePnPRansac(
            obj[idx], img[idx], cam.K, dist, iterationsCount=c.max_iterations, reprojectionError=c.reprojection_px,
            confidence=c.confidence, flags=self._FLAGS[c.solver],
        )
        if not found or inl is None or len(inl) < c.min_inliers:
            return MotionEstimate.failed(f"PnP RANSAC found {0 if inl is None else len(inl)} inliers", n)
        sel = idx[np.asarray(inl, np.intp).ravel()]
        if c.refine:
            rvec, tvec = cv2.solvePnPRefineLM(obj[sel], img[sel], cam.K, dist, rvec, tvec)
        T_query_train = se3(np.asarray(cv2.Rodrigues(rvec)[0], np.float64), np.asarray(tvec, np.float64).ravel())
        proj, _ = cv2.projectPoints(obj[sel], rvec, tvec, cam.K, dist)
        rmse_px = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img[sel]) ** 2, axis=1))))
        inliers = np.zeros(n, bool)
        inliers[sel] = True
        return MotionEstimate(True, se3_inverse(T_query_train), inliers, len(sel) / n, rmse_px)


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(Ransac3d)
    registry.add(HomographyRansac)
    registry.add(PnpRansac)
