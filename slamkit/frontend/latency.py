"""The depth stream's latency relative to colour, measured from a recording's own motion.

A Kinect's colour and depth cameras are not synchronized, and a driver stamps each image when it arrives: the
depth image paired with a colour image can have been taken a good part of a frame period earlier, which a
moving camera turns into a pose error (0.4 m/s for 20 ms is 8 mm). The latency is found as in camera-IMU
temporal calibration, by comparing the motion that each stream sees on its own:

- colour: the rotation between colour images ``step`` frames apart, by PnP of one's keypoints on the other's
  (their bearings are the colour image's; the depth gives only their range, which a few milliseconds of
  motion hardly change);
- depth only: the orientation of the depth images, chained from consecutive ICP registrations (no colour
  involved), interpolated (slerp) at any time;

and choosing the latency ``L`` for which the depth orientation over each colour interval shifted by ``L``
(depth stamps = capture time + ``L``) best matches the colour rotation over it (truncated mean angular
difference over a grid of ``L``; pairs resampled for a bootstrap spread).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from ..contract.stages import Matcher, Registration
from ..core.errors import ConfigError, DataError
from ..core.geometry import se3
from ..core.types import CameraModel, Features, Matches, RGBDFrame
from .registrar import Observation, Registrar

__all__ = ["LatencyEstimate", "estimate_depth_latency", "estimate_latency_of"]

F64 = NDArray[np.float64]
#: a colour/depth rotation difference above this counts as this much (a bad essential matrix or ICP)
TRUNCATE_DEG = 2.0
#: a bootstrap spread (84th - 16th percentile) wider than this says the data do not determine the latency
MAX_SPREAD_S = 0.010
MIN_INLIERS = 15


@dataclass(frozen=True)
class LatencyEstimate:
    """``latency_s``: depth images were taken that long before their stamps, on the colour stamps' clock;
    ``interval_s``: the 16th-84th percentile of bootstrap estimates; ``determined``: the minimum is inside the
    searched range and the spread is below ``MAX_SPREAD_S``; ``cost_deg``: mean truncated rotation
    difference at each of ``offsets_s``."""

    latency_s: float
    interval_s: tuple[float, float]
    n_pairs: int
    determined: bool
    offsets_s: F64
    cost_deg: F64

    @property
    def mismatch_at_zero_deg(self) -> float:
        return float(self.cost_deg[np.argmin(np.abs(self.offsets_s))])

    def line(self) -> str:
        lo, hi = self.interval_s
        return (f"depth latency {self.latency_s * 1000:+.1f} ms (bootstrap 16-84 %: {lo * 1000:+.1f} to {hi * 1000:+.1f} "
                f"ms) from {self.n_pairs} colour frame pairs; rotation mismatch {self.mismatch_at_zero_deg:.3f} deg at "
                f"0 ms, {self.cost_deg.min():.3f} deg at the minimum")

    def record(self) -> dict[str, Any]:
        """The estimate as stats.json keeps it (milliseconds)."""
        return {"estimate_ms": round(self.latency_s * 1e3, 1), "interval_ms": [round(v * 1e3, 1) for v in self.interval_s],
                "pairs": self.n_pairs, "determined": self.determined,
                "mismatch_deg_at_0": round(self.mismatch_at_zero_deg, 3),
                "mismatch_deg_at_estimate": round(float(self.cost_deg.min()), 3)}


def estimate_latency_of(registrar: Registrar, frames: Iterable[RGBDFrame], step: int = 2) -> LatencyEstimate:
    """The depth stream's latency from ``frames`` (in time order, as the source gave them), each observed by
    ``registrar`` (its preprocessing, features and ICP preparation)."""
    st = registrar.stages
    if st.features is None or st.matcher is None or st.registration is None:
        raise ConfigError("the depth latency is estimated with features, a matcher and a registration stage; "
                          "the config lacks one")
    return estimate_depth_latency((registrar.observe(f) for f in frames), st.matcher, st.registration, step=step)


def estimate_depth_latency(
    observations: Iterable[Observation],
    matcher: Matcher[Any],
    registration: Registration[Any, Any],
    step: int = 2,
    max_latency_s: float = 0.06,
    resolution_s: float = 0.001,
    n_bootstrap: int = 200,
) -> LatencyEstimate:
    """Latency of the depth stream from frames in time order, each observed with its features and its cloud
    prepared by ``registration`` (``slamkit.frontend.registrar.Registrar.observe``)."""
    pairs: list[tuple[float, float, F64]] = []  # colour stamps a, b and the rotation of b in a
    depth_t: list[float] = []
    depth_R: list[F64] = []
    segment: list[int] = []  # depth chain segment of each frame (a failed registration starts a new one)
    window: deque[tuple[float, Features]] = deque(maxlen=step)
    prev = None
    velocity = np.eye(4)
    for obs in observations:
        frame, feats, prepared = obs.frame, obs.features, obs.prepared
        if prepared is None or feats is None:  # no depth (a covered lens, a dropout): the depth chain breaks here
            prev, velocity = None, np.eye(4)
            window.clear()
            continue
        t_c, t_d = frame.stamps
        R, seg = np.eye(3), segment[-1] + 1 if segment else 0  # a new chain segment unless registered below
        if prev is not None:
            res = registration.register(prepared, prev, velocity, None)
            if res.success:
                velocity = res.T_target_source
                R, seg = depth_R[-1] @ velocity[:3, :3], segment[-1]
            else:
                velocity = np.eye(4)
        depth_t.append(t_d)
        depth_R.append(R)
        segment.append(seg)
        prev = prepared
        if len(window) == step:
            R_ab = _colour_rotation(window[0][1], feats, matcher, frame)
            if R_ab is not None:
                pairs.append((window[0][0], t_c, R_ab))
        window.append((t_c, feats))
    offsets = np.arange(-max_latency_s, max_latency_s + resolution_s / 2, resolution_s)
    errors = _rotation_differences(pairs, np.asarray(depth_t), np.stack(depth_R) if depth_R else np.zeros((0, 3, 3)),
                                   np.asarray(segment), offsets)
    if len(errors) < 10:
        raise DataError(
            f"only {len(errors)} colour frame pairs with a rotation and depth on both sides of them; the latency needs "
            "a recording with textured views and steady depth (use more frames)"
        )
    cost = errors.mean(axis=0)
    best = _refine(offsets, cost)
    rng = np.random.default_rng(0)
    boots = [offsets[np.argmin(errors[rng.integers(0, len(errors), len(errors))].mean(axis=0))] for _ in range(n_bootstrap)]
    lo, hi = (float(v) for v in np.percentile(boots, [16, 84]))
    k = int(np.argmin(cost))
    determined = 0 < k < len(offsets) - 1 and hi - lo <= MAX_SPREAD_S
    return LatencyEstimate(best, (lo, hi), len(errors), determined, offsets, cost)


def _colour_rotation(a: Features, b: Features, matcher: Matcher[Any], frame: RGBDFrame) -> F64 | None:
    """Rotation of the colour camera at ``b`` in the colour camera at ``a``: PnP of ``b``'s keypoints on ``a``'s
    keypoints lifted along their colour rays (the depth gives only their range, which a few milliseconds
    hardly change; unlike an essential matrix, the known structure keeps sideways motion out of the rotation)."""
    T = colour_motion(a, b, matcher.match(b, a), frame.camera)
    return None if T is None else T[:3, :3]


def colour_motion(a: Features, b: Features, m: Matches, camera: CameraModel, min_inliers: int = MIN_INLIERS) -> F64 | None:
    """Pose of the colour camera at ``b`` in the one at ``a`` (T_a_b) by PnP RANSAC of ``b``'s keypoints on
    ``a``'s lifted points, matched by ``m`` (query ``b``, train ``a``); None with fewer than ``min_inliers``."""
    ok = np.isfinite(a.points_cam[m.train_idx, 2])
    if ok.sum() < min_inliers:
        return None
    obj = a.points_cam[m.train_idx[ok]].astype(np.float64)
    img = b.keypoints_px[m.query_idx[ok]].astype(np.float64)
    dist = np.asarray(camera.distortion, np.float64) if camera.has_distortion else None
    found, rvec, tvec, inliers = cv2.solvePnPRansac(obj, img, camera.K, dist, iterationsCount=200, reprojectionError=2.0,
                                                    flags=cv2.SOLVEPNP_SQPNP)
    if not found or inliers is None or len(inliers) < min_inliers:
        return None
    R = cv2.Rodrigues(rvec)[0]  # T_b_a
    return se3(R.T, -R.T @ tvec.ravel())


def _rotation_differences(
    pairs: list[tuple[float, float, F64]], depth_t: F64, depth_R: F64, segment: NDArray[np.int64], offsets: F64
) -> F64:
    """Per colour pair (rows) and latency (columns): the angle (deg, truncated) between the colour rotation
    and the depth chain's rotation over the pair's interval moved to the depth stamps; only pairs whose moved
    intervals stay inside one chain segment at every latency."""
    rows = []
    for seg in np.unique(segment):
        sel = segment == seg
        if sel.sum() < 2:
            continue
        t, R = depth_t[sel], depth_R[sel]
        order = np.argsort(t)
        slerp = Slerp(t[order], Rotation.from_matrix(R[order]))
        inside = [(a, b, Rc) for a, b, Rc in pairs if a + offsets[0] >= t.min() and b + offsets[-1] <= t.max()]
        if not inside:
            continue
        ta = np.array([p[0] for p in inside])
        tb = np.array([p[1] for p in inside])
        Rc = Rotation.from_matrix(np.stack([p[2] for p in inside]))
        cols = []
        for L in offsets:
            Rd = slerp(ta + L).inv() * slerp(tb + L)
            cols.append(np.degrees((Rd.inv() * Rc).magnitude()))
        rows.append(np.minimum(np.stack(cols, axis=1), TRUNCATE_DEG))
    return np.concatenate(rows) if rows else np.zeros((0, len(offsets)))


def _refine(x: F64, y: F64) -> float:
    """The minimum of ``y`` over the grid ``x``, refined by a parabola through it and its neighbours."""
    k = int(np.argmin(y))
    if 0 < k < len(x) - 1:
        den = y[k - 1] - 2 * y[k] + y[k + 1]
        if den > 0:
            return float(x[k] + 0.5 * (y[k - 1] - y[k + 1]) / den * (x[1] - x[0]))
    return float(x[k])
