"""What a run gives back: its poses, its stats (what ``stats.json`` holds) and a summary for people and tables."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.errors import SlamkitError
from ..core.evaluation import absolute_trajectory_error, evaluate
from ..core.types import StampedPose
from ..frontend.record import FrameRecord

__all__ = ["STAGES", "RunResult", "evaluate_run", "in_map", "stage_stats", "stats_row"]

F64 = NDArray[np.float64]

#: the timed stages of a frame, in pipeline order ("decode" runs in the reader thread, beside the others)
STAGES = ("decode", "decode_wait", "preprocess", "features", "flow", "matching", "estimation", "icp_prepare", "icp",
          "revisit", "backend", "mapper_wait", "relocalization")


@dataclass
class RunResult:
    """A finished (or stopped) run: ``poses`` one per tracked frame (camera-to-world, after the pose graph where the
    mapping succeeded), ``stats`` what ``stats.json`` in ``output_dir`` holds, and the summary figures."""

    output_dir: Path
    poses: list[StampedPose] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    frames: int = 0
    tracked: int = 0
    lost: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    dropped: int = 0
    error: str | None = None
    stage_ms: dict[str, dict[str, float]] = field(default_factory=dict)
    evaluation: dict[str, Any] | None = None
    mapping: dict[str, Any] | None = None
    warnings: list[str] = field(default_factory=list)
    #: a run fed over the network (slamkit serve): the robot, its stream and what the network cost
    stream: dict[str, Any] | None = None
    #: what the run measured of its sensor before it started (``slamkit.session.calibration``)
    calibration: dict[str, Any] | None = None
    #: a run in a map file (``--map``): the file, the saved and new keyframes, which frames were localized in it
    map: dict[str, Any] | None = None

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def mapping_failed(self) -> bool:
        return bool(self.mapping and "error" in self.mapping)

    def lines(self) -> list[str]:
        """The run's summary, a line per topic, as ``slamkit run`` prints it."""
        out = [
            f"{self.frames} frames: {self.tracked} tracked, {self.lost} lost, {self.fps:.1f} frames/s "
            f"({self.wall_s:.1f} s)" + (f", {self.dropped} dropped to keep up" if self.dropped else "")
            + (" [interrupted]" if self.interrupted else ""),
        ]
        if self.stage_ms:
            parts = [f"{k} {v['median']:.1f}" for k, v in self.stage_ms.items() if k != "total"]
            out.append("median ms/frame: " + ", ".join(parts) + f"; total {self.stage_ms['total']['median']:.1f}")
        out += _mapping_lines(self.mapping)
        if self.evaluation and "ate" in self.evaluation:
            a, o = self.evaluation["ate"], self.evaluation["ate_odometry"]
            out.append(f"ATE vs ground truth: RMSE {a['rmse_m'] * 100:.2f} cm optimized, {o['rmse_m'] * 100:.2f} cm odometry "
                       f"over {a['n_pairs']} poses")
            if "ate_in_map" in self.evaluation:
                m = self.evaluation["ate_in_map"]
                out.append(f"ATE of the frames in the map alone: {m['rmse_m'] * 100:.2f} cm over {m['n_pairs']} poses")
            if "ate_in_saved_frame" in self.evaluation and "rmse_m" in self.evaluation["ate_in_saved_frame"]:
                m = self.evaluation["ate_in_saved_frame"]
                out.append(f"ATE in the saved map's frame (its first session's alignment, not aligned again): "
                           f"{m['rmse_m'] * 100:.2f} cm over {m['n_pairs']} poses")
        elif self.evaluation and "error" in self.evaluation:
            out.append(f"no ATE: {self.evaluation['error']}")
        out += _map_lines(self.map)
        out += [f"warning: {w}" for w in self.warnings]
        if self.error:
            out.append(f"stopped on error: {self.error}")
        out.append(f"outputs in {self.output_dir}")
        return out


def _map_lines(m: dict[str, Any] | None) -> list[str]:
    if not m:
        return []
    if "localized" not in m:
        return [f"map {m['file']}: a new map, {m['new_keyframes']} keyframes saved"]
    n_out = len(m["not_localized"])
    opened = (f"{m['saved_keyframes']} saved keyframes (opened in {m['open_s'] + m['load_s']:.2f} s)"
              if m["saved_keyframes"] else "a new map")
    return [f"map {m['file']}: {opened}; {m['localized']} frames localized in it, {n_out} not (stats.json "
            "map.not_localized)" + ("" if m["localize"] else f"; {m['new_keyframes']} keyframes added")]


def _mapping_lines(m: dict[str, Any] | None) -> list[str]:
    if not m:
        return []
    if "error" in m:
        return [f"mapping failed ({m['error']}): trajectory.txt holds the odometry chain, and no map or graph was written"]
    if "shared_map" in m:  # a robot's run in the map robots share: the map goes on after it
        out = [f"{m['keyframes']} keyframes in the shared map so far, {m['loops_accepted']} loop closures; its map "
               f"files are written to {m['shared_map']} when the server stops"]
    else:
        out = [f"{m['keyframes']} keyframes, {m['loops_accepted']} loop closures, map {m['map_points']} points"]
    apart = [g["segment"] for g in m["segments"] if not g["in_map"]]
    if len(m["segments"]) > 1:
        n = len(m["segments"]) - 1
        out.append(f"tracking restarted {'once' if n == 1 else f'{n} times'} after it stayed lost: "
                   + (f"segments {apart} are not joined to the map (placed only where tracking was lost; "
                      "map_segment*.ply)" if apart else "every segment was joined to the map by a verified edge"))
    return out


def stage_stats(timings: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Median, 95th percentile and mean milliseconds of every timed stage over the frames' timings."""
    out: dict[str, dict[str, float]] = {}
    for stage in (*STAGES, "total"):
        vals = np.array([t[stage] for t in timings if stage in t])
        if vals.size:
            out[stage] = {"median": float(np.median(vals)), "p95": float(np.percentile(vals, 95)), "mean": float(vals.mean())}
    return out


def stats_row(stats: dict[str, Any], stages: tuple[str, ...] = (*STAGES, "total")) -> dict[str, Any]:
    """A run's stats (``stats.json``) as one flat table row: counts, ATE and RPE (cm, deg), milliseconds by stage
    (median and p95), the mapper's keyframe milliseconds. Comparisons and benchmarks tabulate these."""
    row: dict[str, Any] = {"frames": stats.get("frames"), "lost": stats.get("lost"), "fps": stats.get("fps")}
    ev = stats.get("evaluation") or {}
    if "ate" in ev:
        row["ate_cm"] = round(ev["ate"]["rmse_m"] * 100, 3)
        row["ate_odometry_cm"] = round(ev["ate_odometry"]["rmse_m"] * 100, 3)
        rpe = ev.get("rpe", {})
        for key, col, scale in (("per_frame_translation_m", "rpe_frame_cm", 100.0), ("per_second_translation_m", "rpe_second_cm", 100.0),
                                ("per_frame_rotation_deg", "rpe_frame_deg", 1.0), ("per_second_rotation_deg", "rpe_second_deg", 1.0)):
            if key in rpe and "rmse" in rpe[key]:
                row[col] = round(rpe[key]["rmse"] * scale, 3)
    sm = stats.get("stage_ms") or {}
    for stage in stages:
        if stage in sm:
            row[f"{stage}_median_ms"] = round(sm[stage]["median"], 2)
            row[f"{stage}_p95_ms"] = round(sm[stage]["p95"], 2)
    kf = (stats.get("mapping") or {}).get("keyframe_ms") or {}
    if kf:
        row["keyframe_median_ms"] = round(kf["median"], 2)
    latency = (stats.get("calibration") or {}).get("depth_latency")
    if latency:  # measured before the run: neither in its frames per second nor in its stages
        row["depth_latency_ms"] = round(latency["applied_s"] * 1e3, 1) if latency["determined"] else None
        row["latency_estimate_s"] = round(latency["ms"] / 1e3, 1)
    return row


def evaluate_run(tracked: list[tuple[float, F64]], final: F64, gt: list[StampedPose],
                 inside: NDArray[np.bool_] | None) -> dict[str, Any]:
    """A run's evaluation against its ground truth: the ATE of its ``final`` poses (one per ``tracked`` frame), of
    its odometry (the ``tracked`` poses), and, where some frames' segments stayed out of the map (``inside``), of
    those in it; the error, where it cannot be evaluated."""
    t_gt = np.array([p.timestamp for p in gt])
    T_gt = np.array([p.T_world_cam for p in gt])
    t = np.array([s for s, _ in tracked])
    try:
        ev = evaluate(t, final, t_gt, T_gt)
        ev["ate_odometry"] = absolute_trajectory_error(t, np.array([T for _, T in tracked]), t_gt, T_gt).as_dict()
        if inside is not None and len(inside) == len(final) and inside.sum() >= 3:  # a segment stayed apart
            ev["ate_in_map"] = absolute_trajectory_error(t[inside], final[inside], t_gt, T_gt).as_dict()
        return ev
    except SlamkitError as exc:
        return {"error": str(exc)}


def in_map(records: list[FrameRecord], mapping: dict[str, Any] | None) -> NDArray[np.bool_] | None:
    """Per tracked frame, whether its segment is in the map; None when every segment is."""
    segments = (mapping or {}).get("segments", [])
    if all(g["in_map"] for g in segments):
        return None
    inside = {g["segment"] for g in segments if g["in_map"]}
    return np.array([r.segment in inside for r in records if r.status == "ok"], bool)

