"""Where does a run's error come from: its keyframe graph or its frames' registrations to their keyframes?
(a diagnostic, needs ground truth)

Reads a run folder (``stats.json``, ``keyframes.g2o``, ``trajectory.txt``) and the recording's ground truth, and
prints:
- every graph edge (odometry, local, revisit, loop) against the ground-truth relative pose between its two
  keyframes (at their stamps + OFFSET): translation and rotation error;
- the run's ATE, and its ATE with every keyframe moved to its ground-truth pose while each frame keeps its pose
  relative to its keyframe: what is left is the frames' share; the drop is the keyframe graph's.

    python benchmarks/keyframe_edges.py RUN_DIR ../shared/data/tum_fr1_rpy_head150 [--offset -0.02]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from slamkit.core.evaluation import absolute_trajectory_error
from slamkit.core.geometry import interpolate_poses, rotation_angle_deg, se3_inverse
from slamkit.io.trajectory import read_tum


def read_g2o(path: Path) -> tuple[dict[int, np.ndarray], list[tuple[int, int, np.ndarray]]]:
    """Vertices (id -> 4x4) and edges (a, b, T_a_b) of a 3D g2o file, read by GTSAM."""
    import gtsam

    graph, values = gtsam.readG2o(str(path), True)
    vertices = {int(k): values.atPose3(k).matrix() for k in values.keys()}
    edges = []
    for i in range(graph.size()):
        f = graph.at(i)
        if isinstance(f, gtsam.BetweenFactorPose3):
            a, b = f.keys()
            edges.append((int(a), int(b), f.measured().matrix()))
    return vertices, edges


def keyframe_records(stats: dict) -> dict[int, dict]:
    """Keyframe id -> the per-frame record of the frame that became it (ids are given in order to the frames
    flagged new_keyframe)."""
    records = [r for r in stats["per_frame"] if r["status"] == "ok" and r.get("new_keyframe")]
    return dict(enumerate(records))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a run folder written by `slamkit run`")
    ap.add_argument("recording", type=Path, help="the TUM folder it ran on (with groundtruth.txt)")
    ap.add_argument("--offset", type=float, default=0.0, help="ground truth taken at stamp + OFFSET (s)")
    args = ap.parse_args()
    stats = json.loads((args.run / "stats.json").read_text())
    vertices, edges = read_g2o(args.run / "keyframes.g2o")
    t_gt, T_gt = read_tum(args.recording / "groundtruth.txt")
    t, T = read_tum(args.run / "trajectory.txt")

    tracked = [r for r in stats["per_frame"] if r["status"] == "ok"]
    kf_records = keyframe_records(stats)
    kf_stamp = {k: r["timestamp"] for k, r in kf_records.items()}
    kf_of, newest = [], -1  # each tracked frame's keyframe
    for r in tracked:
        newest += bool(r.get("new_keyframe"))
        kf_of.append(newest if r.get("new_keyframe") else r["keyframe"])
    if len(tracked) != len(t):
        raise SystemExit(f"{args.run}: {len(t)} poses in trajectory.txt but {len(tracked)} tracked frames in stats.json")

    def truth(stamps: list[float]) -> np.ndarray:
        return interpolate_poses(t_gt, T_gt, np.asarray(stamps) + args.offset)

    kinds = {(e["a"], e["b"]): e["kind"] for e in (stats.get("mapping") or {}).get("edges", [])}
    t0 = kf_stamp[0]
    print("| edge | keyframe times s | kind | true motion cm / deg | error cm | error deg |")
    print("|---|---|---|---|---|---|")
    errors = []
    for a, b, T_ab in edges:
        Ga, Gb = truth([kf_stamp[a], kf_stamp[b]])
        G = se3_inverse(Ga) @ Gb
        D = se3_inverse(G) @ T_ab
        errors.append((np.linalg.norm(D[:3, 3]), rotation_angle_deg(D[:3, :3])))
        print(f"| {a}->{b} | {kf_stamp[a] - t0:.2f}->{kf_stamp[b] - t0:.2f} | {kinds.get((a, b), '?')} | "
              f"{np.linalg.norm(G[:3, 3]) * 100:.1f} / {rotation_angle_deg(G[:3, :3]):.1f} | "
              f"{errors[-1][0] * 100:.2f} | {errors[-1][1]:.2f} |")
    e = np.array(errors)
    print(f"\n{len(edges)} edges: mean error {e[:, 0].mean() * 100:.2f} cm, {e[:, 1].mean():.2f} deg")

    G_kf = dict(zip(kf_stamp, truth(list(kf_stamp.values()))))
    moved = np.array([G_kf[k] @ se3_inverse(vertices[k]) @ Ti for Ti, k in zip(T, kf_of)])
    ate = absolute_trajectory_error(t, T, t_gt, T_gt).rmse_m
    ate_kf = absolute_trajectory_error(t, moved, t_gt, T_gt).rmse_m
    print(f"ATE {ate * 100:.2f} cm; with ground-truth keyframes {ate_kf * 100:.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
