#!/usr/bin/env python3
"""The front page's picture: slamkit run on the synthetic room, the camera circling it once and a bit: the fused map
seen from above with the estimated and the true camera path, beside the floor plan the run wrote.

    python docs/assets/make_figure.py        # writes docs/assets/synthetic_room.png
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from plyfile import PlyData

import slamkit

HERE = Path(__file__).resolve().parent
LOOP = ["source.type=synthetic", "source.path=loop", "source.n_frames=150", "source.turns=1.15",
        "source.translation_m=0.5", "source.width=320", "source.height=240"]


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        result = slamkit.run(slamkit.open_recording(overrides=LOOP), output=Path(tmp) / "run")
        ply = PlyData.read(str(result.output_dir / "map.ply"))["vertex"]
        plan = cv2.imread(str(result.output_dir / "floorplan.png"))[..., ::-1]
        gt = slamkit.Session.open(slamkit.open_recording(overrides=LOOP)).source().ground_truth() or []
    xyz = np.stack([ply["x"], ply["y"], ply["z"]], axis=1)
    rgb = np.stack([ply["red"], ply["green"], ply["blue"]], axis=1) / 255.0
    est = np.array([p.T_world_cam[:3, 3] for p in result.poses])
    true = np.array([p.T_world_cam[:3, 3] for p in gt])
    # the run's world is its first camera: put the true path in it (the first poses coincide)
    T0 = gt[0].T_world_cam
    true = (true - T0[:3, 3]) @ T0[:3, :3]
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.2))
    keep = (xyz[:, 1] > -1.0) & (xyz[:, 1] < 0.9)  # camera frame: y down; leave the ceiling out
    a.scatter(xyz[keep, 0], xyz[keep, 2], s=0.3, c=rgb[keep], rasterized=True)
    a.plot(true[:, 0], true[:, 2], "k--", lw=1.5, label="true camera path")
    a.plot(est[:, 0], est[:, 2], "r-", lw=1.5, label="slamkit")
    a.set(aspect="equal", xlabel="x (m)", ylabel="z (m)",
          title=f"map.ply from above, {len(result.poses)} frames, ATE {result.evaluation['ate']['rmse_m'] * 100:.2f} cm")
    a.legend(loc="upper right", fontsize=8)
    b.imshow(plan)
    b.set(title="floorplan.png (free, occupied, unknown, camera path)", xticks=[], yticks=[])
    fig.tight_layout()
    fig.savefig(HERE / "synthetic_room.png", dpi=90)
    print(f"wrote {HERE / 'synthetic_room.png'}")


if __name__ == "__main__":
    main()
