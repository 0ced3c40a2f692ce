"""IRLS robust ICP, the thesis's winner: M-estimator weights on the residuals, scaled by their MAD."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import umeyama

from .dense import Aligned, DenseIcp, IcpConfig, Level, point_to_plane_step

__all__ = ["KERNELS", "Irls", "IrlsConfig", "robust_weights"]

F64 = NDArray[np.float64]

KERNELS: dict[str, tuple[float, Callable[[F64], F64]]] = {
    # name: (default tuning constant c for residuals in units of the robust scale, weight function of u=r/c)
    "huber": (1.345, lambda u: np.where(np.abs(u) <= 1.0, 1.0, 1.0 / np.maximum(np.abs(u), 1e-12))),
    "tukey": (4.685, lambda u: np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)),
    "cauchy": (2.3849, lambda u: 1.0 / (1.0 + u**2)),
    "geman_mcclure": (1.0, lambda u: 1.0 / (1.0 + u**2) ** 2),
    "welsch": (2.9846, lambda u: np.exp(-(u**2))),
}


class IrlsConfig(IcpConfig):
    kernel: Literal["huber", "tukey", "cauchy", "geman_mcclure", "welsch"] = Field("tukey", description="M-estimator")
    tuning: float | None = Field(None, gt=0, description="kernel constant in robust-scale units (default per kernel)")
    metric: Literal["point_to_point", "point_to_plane"] = Field("point_to_plane", description="residual")
    min_scale_m: float = Field(0.002, gt=0, description="floor of the MAD scale (sensor noise level)")


def robust_weights(residuals: F64, kernel: str, tuning: float | None, min_scale: float) -> F64:
    """M-estimator weights of residuals, scaled by the MAD (1.4826 * median |r|)."""
    c0, fn = KERNELS[kernel]
    scale = max(1.4826 * float(np.median(np.abs(residuals))), min_scale)
    return fn(residuals / ((tuning or c0) * scale))


class Irls(DenseIcp[IrlsConfig]):
    """IRLS robust ICP: M-estimator weights (Huber, Tukey, Cauchy, Geman-McClure, Welsch) with MAD scale."""

    name = "irls"

    def _align(self, src: Level, tgt: Level, T: F64, max_d: float, corr: tuple[F64, F64] | None, level: int) -> Aligned:
        return self._nn_loop(src.points, tgt, T, max_d, self._step)

    def _step(self, p: F64, q: F64, n: F64 | None, d: F64) -> F64:
        c = self.config
        if c.metric == "point_to_plane" and n is not None:
            r = np.einsum("ij,ij->i", p - q, n)
            w = robust_weights(r, c.kernel, c.tuning, c.min_scale_m)
            return point_to_plane_step(p, q, n, w) if w.sum() > 0 else np.eye(4)
        w = robust_weights(d, c.kernel, c.tuning, c.min_scale_m)
        return umeyama(p, q, weights=w) if np.count_nonzero(w) >= 3 else np.eye(4)
