"""A structured-light depth sensor's disparity gradient, measured from a recording's own motion.

A Kinect-class sensor measures disparity against a reference pattern; a small misalignment of its IR camera
and projector leaves a disparity error that grows across the image, ``1 / z_true = 1 / z - gx x - gy y`` at
normalized image coordinates (x, y). Each frame's depth is then tilted a little, differently on its left and
right. ICP between two frames that turned is biased by it (the scene crosses the image between them), while the
colour camera's own motion between them (PnP of one frame's keypoints on the other's, the depth giving only
their range) barely is. The gradient is found, as the depth latency is (``slamkit.latency``), by comparing
the two: the ``(gx, gy)`` at which ICP's translations between frame pairs best agree with PnP's (truncated
least squares over the pairs, searched one axis after the other on a grid, refined by a parabola).

Only a recording that turns tells: translation alone moves the scene little across the image, and the fit
then reports the gradient undetermined (its minimum at the end of the grid or too shallow).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..contract.stages import FeatureExtractor, Matcher, MotionEstimator, Registration
from ..core.errors import DataError
from ..core.projection import lift_frame_pixels
from ..core.sensor import correct_disparity
from ..core.types import Matches, RGBDFrame
from ..frontend.latency import colour_motion

__all__ = ["DisparityEstimate", "estimate_disparity_gradient"]

F64 = NDArray[np.float64]
#: a pair's translation difference counts at most this much (a bad PnP or ICP)
TRUNCATE_M = 0.03
#: the cost must rise by this fraction of its minimum towards both ends of the grid for a determined axis (the
#: pairs' PnP noise leaves bumps of a few per cent)
MIN_CONTRAST = 0.10


@dataclass(frozen=True)
class DisparityEstimate:
    """``gradient`` (gx, gy) in 1/m; ``grid`` the candidate values searched on each axis; ``cost_x``/``cost_y``
    the truncated sum of squared translation differences (m^2) at each (``cost_x`` with gy = 0, ``cost_y`` with
    the chosen gx); ``determined`` per axis: the minimum lies inside the grid and the cost rises on both sides."""

    gradient: tuple[float, float]
    n_pairs: int
    grid: F64
    cost_x: F64
    cost_y: F64
    determined: tuple[bool, bool]


@dataclass
class _Pair:
    a: int
    b: int
    matches: Matches
    seed: F64  # T_a_b from the features, ICP's initial guess


def estimate_disparity_gradient(
    frames: Iterable[RGBDFrame],
    features: FeatureExtractor[Any],
    matcher: Matcher[Any],
    estimator: MotionEstimator[Any],
    registration: Registration[Any, Any],
    gap: int = 6,
    max_gradient: float = 0.06,
    resolution: float = 0.01,
) -> DisparityEstimate:
    """The disparity gradient of the depth of ``frames`` (in time order, preprocessed), from the pairs ``gap``
    frames apart; ``features``, ``matcher``, ``estimator`` and ``registration`` are a pipeline's stages."""
    kept: list[RGBDFrame] = [f for i, f in enumerate(frames) if i % gap == 0]
    if len(kept) < 4:
        raise DataError(f"{len(kept)} frame pairs {gap} frames apart: the disparity gradient needs a longer recording")
    feats = [features.extract(f) for f in kept]
    pairs = []
    for i in range(len(kept) - 1):
        m = matcher.match(feats[i + 1], feats[i])
        est = estimator.estimate(feats[i + 1], feats[i], m, kept[i + 1])
        if est.success:
            pairs.append(_Pair(i, i + 1, m.subset(est.inliers), est.T_target_source))
    if len(pairs) < 3:
        raise DataError(f"only {len(pairs)} frame pairs could be matched: the disparity gradient needs a textured scene")
    grid = np.arange(-max_gradient, max_gradient + resolution / 2, resolution)

    def cost(gradient: tuple[float, float]) -> float:
        moved = [f.with_depth(correct_disparity(f.depth_m, f.camera, gradient)) for f in kept]
        lifted = [replace(ft, points_cam=lift_frame_pixels(f, ft.keypoints_px)) for f, ft in zip(moved, feats)]
        prepared = [registration.prepare(f) for f in moved]
        total = 0.0
        for p in pairs:
            T_colour = colour_motion(lifted[p.a], lifted[p.b], p.matches, kept[p.b].camera)
            icp = registration.register(prepared[p.b], prepared[p.a], p.seed, None)
            diff = TRUNCATE_M if T_colour is None or not icp.success else \
                min(float(np.linalg.norm(T_colour[:3, 3] - icp.T_target_source[:3, 3])), TRUNCATE_M)
            total += diff * diff
        return total

    cost_x = np.array([cost((g, 0.0)) for g in grid])
    gx, det_x = _minimum(grid, cost_x)
    cost_y = np.array([cost((gx, g)) for g in grid])
    gy, det_y = _minimum(grid, cost_y)
    return DisparityEstimate((gx if det_x else 0.0, gy if det_y else 0.0), len(pairs), grid, cost_x, cost_y,
                             (det_x, det_y))


def _minimum(grid: F64, cost: F64) -> tuple[float, bool]:
    """The grid's minimum refined by a parabola through it and its neighbours, and whether it is determined."""
    k = int(np.argmin(cost))
    inside = 0 < k < len(grid) - 1
    contrast = min(cost[0], cost[-1]) - cost[k] > MIN_CONTRAST * max(cost[k], 1e-12)
    if not (inside and contrast):
        return float(grid[k]), False
    c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
    curvature = c0 - 2 * c1 + c2
    offset = 0.5 * (c0 - c2) / curvature if curvature > 0 else 0.0
    return float(grid[k] + np.clip(offset, -0.5, 0.5) * (grid[1] - grid[0])), True
