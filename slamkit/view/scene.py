"""What a view shows, whatever draws it: updates copied out of a run (or read from a finished run's folder).

Frame names: ``slamkit_map`` is slamkit's map frame (the first camera's), ``camera`` the current camera, ``keyframe_N``
each keyframe; ``world`` is the ground truth's frame (motion capture) and ``camera_gt`` the camera there, so a run
seen beside its recording lines up: ``world -> slamkit_map`` is the ground truth's pose at the run's first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transform_points
from ..core.projection import pixel_rays
from ..core.types import CameraModel, RGBDFrame, StampedPose, SurfaceMesh
from ..mapping.voxel_map import VoxelMap

__all__ = [
    "EDGE_COLORS",
    "MAP_FRAME",
    "WORLD_FRAME",
    "FinalUpdate",
    "FrameUpdate",
    "GraphUpdate",
    "KeyframeUpdate",
    "MeshUpdate",
    "StartUpdate",
    "fused_map",
    "keyframe_cloud",
]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]
MAP_FRAME = "slamkit_map"
WORLD_FRAME = "world"
CAMERA_FRAME = "camera"
#: RGBA per kind of pose-graph edge
EDGE_COLORS: dict[str, tuple[float, float, float, float]] = {
    "odometry": (0.6, 0.6, 0.6, 1.0), "local": (0.2, 0.5, 1.0, 1.0), "loop": (1.0, 0.2, 0.2, 1.0),
    "revisit": (1.0, 0.6, 0.0, 1.0), "join": (0.8, 0.2, 1.0, 1.0), "segment": (0.3, 0.3, 0.3, 0.5),
}


@dataclass(frozen=True)
class StartUpdate:
    camera: CameraModel | None
    ground_truth: list[StampedPose] | None


@dataclass(frozen=True)
class FrameUpdate:
    index: int
    stamp: float
    color: NDArray[np.uint8] | None  # None: a finished run's frame, whose images are not shown
    depth_m: F32 | None
    camera: CameraModel
    T_world_cam: F64 | None  # odometry (slamkit_map -> camera); None: lost
    keypoints: F32 | None
    inliers: F32 | None
    status: dict[str, Any]  # tracking state, counts, milliseconds per stage


@dataclass(frozen=True)
class KeyframeUpdate:
    kf_id: int
    stamp: float
    T_world_kf: F64
    points: F32  # in the keyframe's frame
    colors: NDArray[np.uint8]  # RGB


@dataclass(frozen=True)
class GraphUpdate:
    poses: dict[int, F64]
    edges: list[tuple[int, int, str]]


@dataclass(frozen=True)
class MeshUpdate:
    """The surface (in slamkit_map): vertices, triangles, RGB vertex colours."""

    vertices: F32
    triangles: NDArray[np.int32]
    colors: NDArray[np.uint8]

    @staticmethod
    def of(mesh: SurfaceMesh) -> MeshUpdate:
        return MeshUpdate(mesh.vertices, mesh.triangles, np.ascontiguousarray(mesh.colors_bgr[:, ::-1]))


@dataclass(frozen=True)
class FinalUpdate:
    trajectory: list[tuple[float, F64]]  # optimized, one per tracked frame
    map_points: F32
    map_colors: NDArray[np.uint8]  # RGB
    status: dict[str, Any] = field(default_factory=dict)
    floorplan: NDArray[np.uint8] | None = None
    mesh: MeshUpdate | None = None  # the surface at the final poses, where the run has one


def keyframe_cloud(frame: RGBDFrame, step: int = 4) -> tuple[F32, NDArray[np.uint8]]:
    """Every ``step``-th pixel with depth, lifted into the camera frame, with its RGB colour."""
    cam = frame.camera
    rays = pixel_rays(cam)[::step, ::step]
    z = frame.depth_m[::step, ::step]
    ok = np.isfinite(z) & (z > 0)
    zs = z[ok]
    pts = np.column_stack([rays[ok][:, 0] * zs, rays[ok][:, 1] * zs, zs]).astype(np.float32)
    rgb = frame.color[::step, ::step][ok][:, ::-1].copy()
    return pts, rgb


def fused_map(clouds: dict[int, tuple[F32, NDArray[np.uint8]]], poses: dict[int, F64],
              voxel_m: float) -> tuple[F32, NDArray[np.uint8]]:
    """The keyframes' clouds (points in each keyframe's frame, RGB) placed at ``poses`` and fused in ``voxel_m``
    voxels: (points, RGB colours)."""
    vmap = VoxelMap(voxel_m)
    for k, (pts, rgb) in clouds.items():
        vmap.add(transform_points(poses[k], pts), rgb[:, ::-1])
    return vmap.points.astype(np.float32), vmap.colors_bgr[:, ::-1]
