"""Trajectory accuracy with evo, the field's standard tool: ATE and RPE between TUM-format trajectories.

ATE: associate estimate and ground truth by nearest timestamp (``max_dt``, TUM's 0.02 s by default; evo's
own default is 0.01 s), align the estimate with a rigid Umeyama fit (Sim(3) if asked), statistics of the
translation differences; equal to ``evo_ape tum GT EST --align --t_max_diff MAX_DT``.
RPE: relative pose error over 1 frame and over 1 second (as the frames spanning it), translation (m) and
rotation (deg).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import DataError
from .geometry import interpolate_poses, quat_xyzw_from_rotation
from .types import StampedPose

__all__ = ["AteResult", "absolute_trajectory_error", "associate", "ate_in_frame", "evaluate", "map_in_ground_truth",
           "pose_alignment", "scan_time_offset"]

F64 = NDArray[np.float64]
#: the widest stamp-offset scan (s)
MAX_SCAN_OFFSET_S = 1.0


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
    for i, j in zip(cand_i[order], cand_j[order]):  # at most 2N candidates, once per evaluation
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

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _evo_trajectory(t: NDArray[np.float64], T: NDArray[np.float64]) -> Any:
    from evo.core.trajectory import PoseTrajectory3D

    q = quat_xyzw_from_rotation(T[:, :3, :3])
    return PoseTrajectory3D(positions_xyz=T[:, :3, 3], orientations_quat_wxyz=q[:, [3, 0, 1, 2]], timestamps=np.asarray(t))


def _check_max_dt(max_dt: float) -> None:
    if not (math.isfinite(max_dt) and max_dt > 0):
        raise DataError(f"the association tolerance {max_dt} s must be a positive number of seconds (TUM: 0.02)")


def _synced(t_est: F64, T_est: F64, t_gt: F64, T_gt: F64, max_dt: float, min_pairs: int) -> tuple[Any, Any]:
    _check_max_dt(max_dt)
    from evo.core import sync

    order = np.argsort(t_gt)
    ref = _evo_trajectory(np.asarray(t_gt)[order], np.asarray(T_gt)[order])
    est = _evo_trajectory(np.asarray(t_est), np.asarray(T_est))
    try:
        ref, est = sync.associate_trajectories(ref, est, max_diff=max_dt)
        n = est.num_poses
    except sync.SyncException:
        n = 0
    if n < min_pairs:
        raise DataError(
            f"only {n} of {len(t_est)} estimated poses have a ground-truth pose within {max_dt} s "
            f"(need {min_pairs}); check that both files use the same clock"
        )
    return ref, est


def absolute_trajectory_error(
    t_est: NDArray[np.float64],
    T_est: NDArray[np.float64],
    t_gt: NDArray[np.float64],
    T_gt: NDArray[np.float64],
    max_dt: float = 0.02,
    with_scale: bool = False,
    min_pairs: int = 3,
) -> AteResult:
    """ATE of estimated camera-to-world poses (Nx4x4) against ground truth (Mx4x4), via evo."""
    ref, est = _synced(t_est, T_est, t_gt, T_gt, max_dt, min_pairs)
    return _ate(ref, est, with_scale, len(t_est))[0]


def scan_time_offset(
    t_est: NDArray[np.float64],
    T_est: NDArray[np.float64],
    t_gt: NDArray[np.float64],
    T_gt: NDArray[np.float64],
    max_offset: float = 0.05,
    step: float = 0.005,
    max_dt: float = 0.02,
) -> list[tuple[float, float]]:
    """(offset s, ATE RMSE m) with ``offset`` added to the estimate's stamps, over [-max_offset, max_offset].

    A sensor-latency diagnostic, not a score: where the minimum is far from 0, the camera's stamps and the
    ground truth's clock disagree (driver latency, an unsynchronized mocap) by about that much, and the ATE at
    offset 0 carries velocity times that lag. The ground truth is interpolated at the shifted stamps (linear
    in position, slerp in rotation; only between samples at most ``max_dt`` from the stamp), so that steps
    finer than its sampling interval still count. Benchmarks report the ATE at offset 0, by association. An offset
    at which fewer than half of the poses meet the ground truth is left out (its ATE would be of a few poses)."""
    if not (math.isfinite(max_offset) and 0 < max_offset <= MAX_SCAN_OFFSET_S):
        raise DataError(f"the offset scan's range {max_offset} s must be positive and at most {MAX_SCAN_OFFSET_S} s "
                        "(a sensor's latency is milliseconds; a larger lag means the clocks differ: use --offset)")
    _check_max_dt(max_dt)
    order = np.argsort(t_gt)
    tg, Tg = np.asarray(t_gt, np.float64)[order], np.asarray(T_gt, np.float64)[order]
    n = round(max_offset / step)
    out = []
    for k in range(-n, n + 1):
        shift = k * step
        t = np.asarray(t_est, np.float64) + shift
        j = np.clip(np.searchsorted(tg, t), 1, len(tg) - 1)
        ok = (t >= tg[0]) & (t <= tg[-1]) & (np.minimum(t - tg[j - 1], tg[j] - t) <= max_dt)
        if ok.sum() < max(3, len(t) / 2):
            continue
        ref = _evo_trajectory(t[ok], interpolate_poses(tg, Tg, t[ok]))
        est = _evo_trajectory(t[ok], np.asarray(T_est)[ok])
        out.append((shift, _ate(ref, est, False, len(t))[0].rmse_m))
    return out


def _ate(ref: Any, est: Any, with_scale: bool, n_estimated: int) -> tuple[AteResult, F64]:
    """ATE of associated evo trajectories and the alignment ``T_ref_est`` (scale folded into its rotation where
    ``with_scale``); aligns a copy, so ``est`` stays as estimated."""
    import copy

    from evo.core.geometry import GeometryException

    aligned = copy.deepcopy(est)
    try:
        r, t, scale = aligned.align(ref, correct_scale=with_scale)
    except GeometryException as exc:
        raise DataError(f"the trajectories cannot be aligned ({exc}): the poses must span more than a line (a "
                        "trajectory that stands still has no ATE)") from None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(r) * scale, np.asarray(t)
    return _ape(ref, aligned, n_estimated), T


def _ape(ref: Any, est: Any, n_estimated: int) -> AteResult:
    from evo.core import metrics

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    s = ape.get_all_statistics()
    return AteResult(float(s["rmse"]), float(s["mean"]), float(s["median"]), float(s["max"]), est.num_poses, n_estimated)


def ate_in_frame(
    t_est: F64, T_est: F64, t_gt: F64, T_gt: F64, T_gt_est: F64, max_dt: float = 0.02, min_pairs: int = 3,
) -> AteResult:
    """ATE of estimated poses placed in the ground truth's frame by a given ``T_gt_est``, not aligned again: a
    second session in a saved map, scored with the alignment of the session that made the map."""
    T = np.einsum("ij,njk->nik", np.asarray(T_gt_est, np.float64), np.asarray(T_est, np.float64))
    ref, est = _synced(t_est, T, t_gt, T_gt, max_dt, min_pairs)
    return _ape(ref, est, len(t_est))


def evaluate(
    t_est: NDArray[np.float64],
    T_est: NDArray[np.float64],
    t_gt: NDArray[np.float64],
    T_gt: NDArray[np.float64],
    max_dt: float = 0.02,
    with_scale: bool = False,
) -> dict[str, Any]:
    """ATE plus RPE per frame and per second (translation m, rotation deg), as one JSON-able dict."""
    from evo.core import metrics
    from evo.core.units import Unit

    ref, est = _synced(t_est, T_est, t_gt, T_gt, max_dt, 3)  # associated once, for ATE and RPE
    ate, T_gt_est = _ate(ref, est, with_scale, len(t_est))
    out: dict[str, Any] = {"ate": ate.as_dict(), "alignment": "sim3" if with_scale else "se3", "max_dt_s": max_dt,
                           "T_gt_est": T_gt_est.tolist()}
    # evo's RPE counts its delta in frames, metres or degrees: one second is the number of frames that span
    # it at the median frame interval of the associated poses
    per_second = max(1, round(1.0 / float(np.median(np.diff(est.timestamps))))) if est.num_poses > 1 else 1
    out["rpe_frames_per_second"] = per_second
    for label, delta, unit in (("per_frame", 1, Unit.frames), ("per_second", per_second, Unit.frames)):
        for part, rel in (("translation_m", metrics.PoseRelation.translation_part),
                          ("rotation_deg", metrics.PoseRelation.rotation_angle_deg)):
            if delta >= est.num_poses:
                out.setdefault("rpe", {})[f"{label}_{part}"] = {
                    "error": f"not measured: {est.num_poses} matched poses do not span {delta} frame(s)"}
                continue
            rpe = metrics.RPE(rel, delta=delta, delta_unit=unit, all_pairs=False)
            try:
                rpe.process_data((ref, est))
            except (metrics.MetricsException, Exception) as exc:  # too short for this delta
                out.setdefault("rpe", {})[f"{label}_{part}"] = {"error": str(exc)}
                continue
            s = rpe.get_all_statistics()
            out.setdefault("rpe", {})[f"{label}_{part}"] = {k: float(s[k]) for k in ("rmse", "mean", "median", "max")}
    return out


def map_in_ground_truth(ground_truth: list[StampedPose], stamp: float, max_dt: float = 0.05) -> F64 | None:
    """``T_world_map``: slamkit's map frame (the camera at its first frame, stamped ``stamp``) in the ground truth's
    frame, from the ground-truth pose nearest that stamp (None: none within ``max_dt`` s). This places a run beside
    its recording in a viewer; the ATE's alignment (over the whole trajectory) is the one to score it with."""
    if not ground_truth:
        return None
    stamps = np.array([p.timestamp for p in ground_truth])
    i = int(np.argmin(np.abs(stamps - stamp)))
    return ground_truth[i].T_world_cam if abs(stamps[i] - stamp) < max_dt else None


def pose_alignment(t_est: F64, T_est: F64, t_gt: F64, T_gt: F64, max_dt: float = 0.02) -> F64:
    """``T_gt_est`` from whole poses: the chordal mean of ``T_gt @ inv(T_est)`` over the associated frames. The ATE's
    alignment fits positions only, which leaves its rotation ill-determined where the camera mostly turns on the
    spot (14 degrees off on the fr1/rpy excerpt); a map or a mesh placed in the ground truth's frame by it would be
    off for that reason alone."""
    i, j = associate(np.asarray(t_est, np.float64), np.asarray(t_gt, np.float64), max_dt)
    if not len(i):
        raise DataError("no estimated pose is within max_dt of a ground-truth pose")
    D = np.einsum("nij,njk->nik", np.asarray(T_gt)[j], np.linalg.inv(np.asarray(T_est)[i]))
    U, _, Vt = np.linalg.svd(D[:, :3, :3].sum(axis=0))
    out = np.eye(4)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out[:3, 3] = D[:, :3, 3].mean(axis=0)
    return out
