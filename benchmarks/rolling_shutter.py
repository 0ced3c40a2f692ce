"""Does the depth camera's rolling shutter explain a pair's registration error? (a diagnostic, needs ground truth)

For frame pairs of a recording with ground truth, registers the later frame to the earlier one twice with the
default pipeline's stages (features -> RANSAC on the frames as recorded -> ICP): ICP on the depth images as
they are, and on depth images deskewed with the ground-truth motion, as if every row had been read at the frame's
capture time (``slamkit.geometry.deskew_points`` with the ground-truth body velocity and a READOUT top-to-bottom
readout, the image re-rendered nearest point first). Prints each result's error against the ground-truth relative
pose taken at the depth's capture time (stamps + OFFSET).

    python benchmarks/rolling_shutter.py ../shared/data/tum_fr1_rpy_head150 43,50 40,46 46,53 20,24 90,94
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from slamkit.core.geometry import interpolate_poses, rotation_angle_deg, se3_inverse
from slamkit.core.projection import backproject_depth, deskew_points, render_depth
from slamkit.core.types import readable
from slamkit.session.session import Session


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", type=Path, help="a TUM folder with groundtruth.txt")
    ap.add_argument("pairs", nargs="+", help="A,B frame indices")
    ap.add_argument("--readout", type=float, default=0.033, help="top-to-bottom readout time (s)")
    ap.add_argument("--offset", type=float, default=-0.02, help="depth capture time minus its stamp (s)")
    args = ap.parse_args()
    cfg = Session.open(args.recording).config
    source = cfg.build_source()
    wanted = {int(i) for p in args.pairs for i in p.split(",")}
    frames = {f.index: f for f in readable(source.frames()) if f.index in wanted}
    gt = source.ground_truth()
    if not gt:
        raise SystemExit(f"{args.recording} has no ground truth")
    gt_t, gt_T = np.array([p.timestamp for p in gt]), np.stack([p.T_world_cam for p in gt])

    def pose(s: float) -> np.ndarray:
        return interpolate_poses(gt_t, gt_T, np.array([s]))[0]

    stages = {k: cfg.stage(k).build() for k in ("features", "matcher", "estimator", "registration")}
    print(f"| pair | ground truth cm / deg | rigid: error cm / deg | deskewed ({args.readout * 1000:.0f} ms): error cm / deg |")
    print("|---|---|---|---|")
    for pair in args.pairs:
        a, b = (frames[int(i)] for i in pair.split(","))
        T_gt = se3_inverse(pose(a.timestamp + args.offset)) @ pose(b.timestamp + args.offset)
        row = [pair.replace(",", "-"), _fmt(T_gt)]
        for readout in (0.0, args.readout):
            clouds = [_deskew(f, pose, f.timestamp + args.offset, readout) for f in (a, b)]
            row.append(_fmt(se3_inverse(T_gt) @ _register(a, b, *clouds, stages)))
        print("| " + " | ".join(row) + " |")
    return 0


def _deskew(frame, pose, t0: float, readout: float):  # type: ignore[no-untyped-def]
    """The frame with its depth re-rendered as if every row had been read at ``t0`` (the pipeline's deskew, with
    the ground-truth body velocity)."""
    if not readout:
        return frame
    h = 0.01
    D = se3_inverse(pose(t0 - h)) @ pose(t0 + h)
    velocity = np.concatenate([Rotation.from_matrix(D[:3, :3]).as_rotvec(), D[:3, 3]]) / (2 * h)
    cam = dataclasses.replace(frame.camera, depth_readout_s=readout)
    pts, idx = backproject_depth(frame.depth_m, cam)
    return dataclasses.replace(frame, depth_m=render_depth(deskew_points(pts, idx // cam.width, cam, velocity), cam))


def _register(a, b, cloud_a, cloud_b, stages) -> np.ndarray:  # type: ignore[no-untyped-def]
    """T_a_b as the pipeline registers a frame to its keyframe: features and RANSAC on the frames as recorded
    (the keypoints are the colour image's), then ICP on ``cloud_a`` and ``cloud_b`` (the depth to align)."""
    fa, fb = stages["features"].extract(a), stages["features"].extract(b)
    est = stages["estimator"].estimate(fb, fa, stages["matcher"].match(fb, fa), b)
    T_init = est.T_target_source if est.success else np.eye(4)
    reg = stages["registration"]
    return np.asarray(reg.register(reg.prepare(cloud_b), reg.prepare(cloud_a), T_init, None).T_target_source)


def _fmt(T: np.ndarray) -> str:
    return f"{np.linalg.norm(T[:3, 3]) * 100:.2f} / {rotation_angle_deg(T[:3, :3]):.2f}"


if __name__ == "__main__":
    raise SystemExit(main())
