"""Trajectory accuracy: timestamp association and the absolute trajectory error (TUM definition).

ATE: associate estimate and ground truth by nearest timestamp (at most ``max_dt`` apart, each stamp used
once), align the estimate to the ground truth with a rigid Umeyama fit (no scale unless asked), and report
statistics of the translation differences.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import DataError
from .geometry import umeyama

__all__ = ["AteResult", "absolute_trajectory_error", "associate"]


def associate(
    t_a: NDArray[np.float64], t_b: NDArray[np.float64], max_dt: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pairs (i, j) with |t_a[i] - t_b[j]| <= max_dt, each index used at most once, closest pairs first.

    ``t_b`` must be sorted. Equivalent to the TUM benchmark's ``associate.py`` for the nearest candidates.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    pos = np.searchsorted(t_b, t_a)
    cand_i = np.concatenate([np.arange(len(t_a)), np.arange(len(t_a))])
    cand_j = np.concatenate([np.clip(pos - 1, 0, len(t_b) - 1), np.clip(pos, 0, len(t_b) - 1)])
    dt = np.abs(t_a[cand_i] - t_b[cand_j])
    ok = dt <= max_dt
    cand_i, cand_j, dt = cand_i[ok], cand_j[ok], dt[ok]
    order = np.argsort(dt, kind="stable")
    used_a = np.zeros(len(t_a), bool)
    used_b = np.zeros(len(t_b), bool)
    out_i, out_j = [], []
    for i, j in zip(cand_i[order], cand_j[order]):  # at most 2N candidates; cheap
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            out_i.append(i)
            out_j.append(j)
    ii = np.asarray(out_i, np.intp)
    jj = np.asarray(out_j, np.intp)
    order = np.argsort(ii)
    return ii[order], jj[order]


@dataclass(frozen=True)
class AteResult:
    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    n_pairs: int
    n_estimated: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def absolute_trajectory_error(
    t_est: NDArray[np.float64],
    T_est: NDArray[np.float64],
    t_gt: NDArray[np.float64],
    T_gt: NDArray[np.float64],
    max_dt: float = 0.02,
    with_scale: bool = False,
    min_pairs: int = 3,
) -> AteResult:
    """ATE of estimated camera-to-world poses (Nx4x4) against ground truth (Mx4x4)."""
    order = np.argsort(t_gt)
    i, j = associate(t_est, np.asarray(t_gt)[order], max_dt)
    if len(i) < min_pairs:
        raise DataError(
            f"only {len(i)} of {len(t_est)} estimated poses have a ground-truth pose within {max_dt} s "
            f"(need {min_pairs}); check that both files use the same clock"
        )
    p_est = T_est[i, :3, 3]
    p_gt = np.asarray(T_gt)[order][j, :3, 3]
    S = umeyama(p_est, p_gt, with_scale=with_scale)
    err = np.linalg.norm(p_est @ S[:3, :3].T + S[:3, 3] - p_gt, axis=1)
    return AteResult(
        rmse_m=float(np.sqrt(np.mean(err**2))),
        mean_m=float(np.mean(err)),
        median_m=float(np.median(err)),
        max_m=float(np.max(err)),
        n_pairs=len(i),
        n_estimated=len(t_est),
    )
