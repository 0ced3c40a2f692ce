"""Do the depth's motion and the colour camera's motion differ by a lever arm? (a diagnostic)

A run's keyframe edges are ICP's: the motion of the depth cloud. Were that cloud the colour camera's points
shifted by a fixed ``d`` (cloud = colour-frame points + d), every edge's translation would differ from the colour
camera's by ``(R - I) d`` (R the edge's rotation), and a trajectory would come out right once each pose is moved
by ``R_world_cam d``. This script fits ``d`` to a run's edges (Huber IRLS; optional Gaussian prior on d):

- against the colour camera's own motion between the two keyframes: PnP of keyframe a's feature points (lifted
  by its depth) on keyframe b's keypoints, with the run's own config (no ground truth);
- against the ground truth's motion between the keyframes' stamps, where the recording has it;

and prints each ``d`` with its spread, and the ATE of trajectory.txt moved by it. A fit is only as good as the
edges' rotations: an edge rotating about an axis says nothing of d along that axis.

    python benchmarks/lever_arm.py RUN_DIR ../shared/data/tum_fr1_rpy_head150 [--prior-cm 1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from keyframe_edges import keyframe_records, read_g2o

from slamkit.core.evaluation import absolute_trajectory_error
from slamkit.core.geometry import interpolate_poses, se3_inverse
from slamkit.core.types import readable
from slamkit.io.trajectory import read_tum
from slamkit.session.session import Session

#: PnP estimates with fewer inliers are not used
MIN_INLIERS = 30


def fit_lever(edges: list[tuple[np.ndarray, np.ndarray]], prior_m: float | None) -> tuple[np.ndarray, np.ndarray, float]:
    """d (m), its standard deviations and the residual scale from (T_icp, T_other) pairs: t_other - t_icp =
    (R_icp - I) d, Huber-weighted at 1.345 robust sigmas, with an N(0, prior_m) prior per axis if given."""
    M = np.vstack([T[:3, :3] - np.eye(3) for T, _ in edges])
    y = np.concatenate([other[:3, 3] - T[:3, 3] for T, other in edges])
    w, sigma = np.ones(len(y)), 0.01
    prior = np.eye(3) / prior_m if prior_m else np.zeros((3, 3))
    for _ in range(20):
        A = np.vstack([M * (w / sigma)[:, None], prior])
        d = np.linalg.lstsq(A, np.concatenate([y * w / sigma, np.zeros(3)]), rcond=None)[0]
        r = np.abs(M @ d - y)
        sigma = max(1.4826 * float(np.median(r)), 1e-4)
        w = np.sqrt(np.where(r < 1.345 * sigma, 1.0, 1.345 * sigma / np.maximum(r, 1e-12)))
    return d, np.sqrt(np.diag(np.linalg.inv(A.T @ A))), sigma


def colour_motions(run: Path, kf_index: dict[int, int], pairs: list[tuple[int, int]]) -> dict[tuple[int, int], np.ndarray]:
    """PnP motion of the colour camera (T_a_b) for each keyframe pair, with the run's own config's stages."""
    config = Session.open(None, config=run / "config.yaml", overrides=["estimator.type=pnp_ransac"]).config
    source = config.build_source()
    preprocess = [s.build() for s in config.stages["preprocess"]]
    features, matcher, pnp = (config.stage(k).build() for k in ("features", "matcher", "estimator"))
    wanted = set(kf_index.values())
    feats = {}
    for frame in readable(source.frames()):
        if frame.index in wanted:
            for p in preprocess:
                frame = p.apply(frame)
            feats[frame.index] = (frame, features.extract(frame))
        if len(feats) == len(wanted):
            break
    out = {}
    for a, b in pairs:
        (_, A), (frame_b, B) = feats[kf_index[a]], feats[kf_index[b]]
        estimate = pnp.estimate(B, A, matcher.match(B, A), frame_b)
        if estimate.success and estimate.n_inliers >= MIN_INLIERS:
            out[(a, b)] = estimate.T_target_source
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a run folder written by `slamkit run`")
    ap.add_argument("recording", type=Path, nargs="?", help="its TUM folder, for the ground-truth rows")
    ap.add_argument("--prior-cm", type=float, default=None, help="Gaussian prior on each axis of d (default: none)")
    args = ap.parse_args()
    stats = json.loads((args.run / "stats.json").read_text())
    records = keyframe_records(stats)
    _, g2o_edges = read_g2o(args.run / "keyframes.g2o")
    icp = {(a, b): T for a, b, T in g2o_edges if a != b}
    prior = None if args.prior_cm is None else args.prior_cm / 100
    colour = colour_motions(args.run, {k: r["index"] for k, r in records.items()}, list(icp))
    rows = [("colour (PnP), no ground truth", [(icp[k], colour[k]) for k in icp if k in colour])]
    t, T = read_tum(args.run / "trajectory.txt")
    t_gt = T_gt = None
    if args.recording is not None and (args.recording / "groundtruth.txt").exists():
        t_gt, T_gt = read_tum(args.recording / "groundtruth.txt")
        stamps = {k: r["timestamp"] for k, r in records.items()}
        G = {k: interpolate_poses(t_gt, T_gt, np.array([s]))[0] for k, s in stamps.items()}
        rows.append(("ground truth", [(T_ab, se3_inverse(G[a]) @ G[b]) for (a, b), T_ab in icp.items()]))
    print("| motion compared with ICP's | edges | d x / y / z cm | spread cm | residual cm | ATE moved by d cm |")
    print("|---|---|---|---|---|---|")
    if t_gt is not None:
        print(f"| (none: the run as it is) | | | | | {absolute_trajectory_error(t, T, t_gt, T_gt).rmse_m * 100:.2f} |")
    for name, edges in rows:
        if len(edges) < 3:
            print(f"| {name} | {len(edges)} | too few edges | | | |")
            continue
        d, spread, sigma = fit_lever(edges, prior)
        ate = ""
        if t_gt is not None:
            moved = T.copy()
            moved[:, :3, 3] += T[:, :3, :3] @ d
            ate = f"{absolute_trajectory_error(t, moved, t_gt, T_gt).rmse_m * 100:.2f}"
        print(f"| {name} | {len(edges)} | {' / '.join(f'{v * 100:.2f}' for v in d)} | "
              f"{' / '.join(f'{v * 100:.2f}' for v in spread)} | {sigma * 100:.2f} | {ate} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
