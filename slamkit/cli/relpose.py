"""``slamkit relpose``: rotation angle, axis and translation between two frames of a recording."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from ..tools.relpose import relative_pose
from ._common import add_config_options, open_session


def register(sub: Any) -> None:
    rp = sub.add_parser("relpose", help="rotation angle, axis and translation between two frames of a recording")
    rp.add_argument("recording")
    rp.add_argument("frame_a", type=int)
    rp.add_argument("frame_b", type=int)
    add_config_options(rp, "pipeline YAML for the registration stages")
    rp.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    rel = relative_pose(open_session(args.recording, args), args.frame_a, args.frame_b)
    T, axis = rel.T_a_b, rel.axis
    print(f"rotation: {rel.angle_deg:.3f} deg about axis ({axis[0]:+.3f}, {axis[1]:+.3f}, {axis[2]:+.3f}) "
          f"(camera frame of {args.frame_a})")
    print(f"translation: ({T[0, 3]:+.4f}, {T[1, 3]:+.4f}, {T[2, 3]:+.4f}) m, {np.linalg.norm(T[:3, 3]):.4f} m")
    print(f"method: {rel.method}, {rel.n_inliers} feature inliers")
    return 0
