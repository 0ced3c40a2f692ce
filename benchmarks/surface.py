"""The surface (``surface.type=tsdf``) against a mesh fused from every frame of the recording at the ground-truth
poses (the same TSDF: 1 cm voxels, 4 cm truncation, 3 m depth, a voxel meshed once more than 3 frames saw it: Open3D's default).

Per recording and variant: the run's ATE; accuracy (mean distance from the run's mesh to the reference, cm),
completion (mean distance from the reference to the run's mesh, cm) and the completion ratio (share of the
reference within 5 cm of the run's mesh), the run's mesh placed in the ground truth's frame by the trajectory's
alignment to it (whole poses); the frames fused, the median milliseconds to fuse one (in the surface's thread) and the seconds of the
final fusion at the end, the kept frames' memory per frame and the volume's memory (MB, and MB per cubic metre of
the mesh's bounding box), and the run's tracking milliseconds per frame (median, after decoding) with the surface
on. On the synthetic room the reference is also fused from noise-free depth ("exact"), the scene's geometry. On
the excerpts it is fused from the depth as the sensor gave it and, beside it, with the camera's depth model applied
(the freiburg1 camera's disparity gradient, which changes the depth by up to 7 cm at 2 m at the image's edges):
the depth tracking uses and the surface fuses by default (``mapping.surface_depth``).

    python benchmarks/surface.py --write docs/benchmarks/surface.md
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from _tables import Tables
from numpy.typing import NDArray
from plyfile import PlyData
from scipy.spatial import cKDTree
from slamkit_plugins.mapping.tsdf import TsdfConfig, TsdfSurface

import slamkit
from slamkit.core.evaluation import associate, pose_alignment
from slamkit.core.sensor import apply_depth_model
from slamkit.io.trajectory import read_tum
from slamkit.testing import make_tum_folder

ROOT = Path(__file__).resolve().parents[1]
F64 = NDArray[np.float64]
WITHIN_M = 0.05

VARIANTS: dict[str, list[str]] = {
    "off": [],
    "keyframes only": ["surface.type=tsdf", "mapping.surface_every=0"],
    "every 3rd frame (default)": ["surface.type=tsdf"],
    "every 3rd, sensor depth": ["surface.type=tsdf", "mapping.surface_depth=sensor"],
}


def reference(folder: Path, depth_model: bool = False) -> NDArray[np.float32]:
    """Vertices of the mesh fused from every frame of ``folder`` at its ground-truth poses, the frames as the source
    gives them or (``depth_model``) with the camera's depth model applied, as slamkit's tracking sees them."""
    session = slamkit.Session.open(folder)
    source = session.source()
    gt = source.ground_truth() or []
    t_gt = np.array([p.timestamp for p in gt])
    fusion = TsdfSurface(TsdfConfig(min_views=4))  # Open3D's default weight threshold, 3: more than 3 frames
    try:
        for frame in source.frames():
            if not hasattr(frame, "depth_m"):
                continue
            i, j = associate(np.array([frame.timestamp]), t_gt, 0.02)
            if len(i):
                fusion.integrate(apply_depth_model(frame) if depth_model else frame, gt[int(j[0])].T_world_cam)
    finally:
        source.close()
    return fusion.mesh().vertices


def _aligned(trajectory: Path, folder: Path) -> F64:
    """The run's ``T_gt_est`` by whole poses (``pose_alignment``: the ATE's position fit turns the rpy excerpt's
    mesh by 14 degrees)."""
    t, T_est = read_tum(trajectory)
    source = slamkit.Session.open(folder).source()
    gt = source.ground_truth() or []
    source.close()
    return pose_alignment(t, T_est, np.array([p.timestamp for p in gt]), np.array([p.T_world_cam for p in gt]))


def _vertices(path: Path) -> NDArray[np.float32]:
    v = PlyData.read(str(path))["vertex"]
    return np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float32)


def scores(mesh: NDArray[np.float32], ref: NDArray[np.float32]) -> tuple[float, float, float]:
    """(accuracy cm, completion cm, completion ratio)."""
    to_ref = cKDTree(ref).query(mesh)[0]
    to_mesh = cKDTree(mesh).query(ref)[0]
    return float(to_ref.mean() * 100), float(to_mesh.mean() * 100), float((to_mesh < WITHIN_M).mean())


def variant(echo: Tables, name: str, folder: Path, refs: dict[str, NDArray[np.float32]], label: str,
            overrides: list[str], tmp: Path) -> None:
    out = tmp / f"{name}-{label}".replace(" ", "_").replace(",", "")
    r = slamkit.run(folder, output=out, overrides=overrides)
    stats = json.loads((out / "stats.json").read_text())
    ev, ms = stats["evaluation"], stats["stage_ms"]["total"]["median"]
    if not overrides:  # the same run without a surface: what tracking costs alone
        echo(f"| {name} | off | {ev['ate']['rmse_m'] * 100:.2f} | - | - | - | - | - | - | {ms:.1f} |")
        return
    s = stats["mapping"]["surface"]
    T = _aligned(out / "trajectory.txt", folder)
    mesh = _vertices(out / "mesh.ply")
    placed = (mesh @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    extent = np.prod(np.ptp(placed, axis=0))
    cells = []
    for ref_name, ref in refs.items():
        acc, comp, ratio = scores(placed, ref)
        cells.append(f"{ref_name}: {acc:.2f} / {comp:.2f} / {ratio:.3f}")
    mb = 2**20
    echo(f"| {name} | {label} | {ev['ate']['rmse_m'] * 100:.2f} | {'<br>'.join(cells)} | "
         f"{s['frames']} of {r.frames} | {s['integrate_ms']['median']:.0f} | {s['final_s']:.1f} | "
         f"{s['kept_bytes'] / s['frames'] / mb:.2f} | {s['volume_bytes'] / mb:.0f} ({s['volume_bytes'] / mb / extent:.0f}/m³) | "
         f"{ms:.1f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    echo = Tables("The surface against a fusion at the ground truth", __doc__.split("\n\n")[1].replace("\n", " "),
                  args.write)
    echo("| recording | fused | ATE cm | accuracy / completion cm / ratio (5 cm) | frames fused | ms per fusion | "
         "final fusion s | kept MB per frame | volume MB | tracking ms/frame |")
    echo("|---|---|---|---|---|---|---|---|---|---|")
    data = ROOT.parent / "shared" / "data"
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        room = make_tum_folder(tmp / "room", ["source.path=loop", "source.n_frames=120", "source.width=640",
                                              "source.height=480"])
        exact = make_tum_folder(tmp / "room-exact", ["source.path=loop", "source.n_frames=120", "source.width=640",
                                                     "source.height=480", "source.noise=false"])
        recordings = [("synthetic room loop", room, {"fused at GT": reference(room), "exact": reference(exact)})]
        for sub in ("tum_fr1_xyz_head150", "tum_fr1_rpy_head150"):
            if (data / sub).exists():
                recordings.append((sub.replace("tum_", "").replace("_head150", " excerpt"), data / sub,
                                   {"sensor depth at GT": reference(data / sub),
                                    "depth model at GT": reference(data / sub, depth_model=True)}))
        for name, folder, refs in recordings:
            for label, overrides in VARIANTS.items():
                variant(echo, name, folder, refs, label, overrides, tmp)
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
