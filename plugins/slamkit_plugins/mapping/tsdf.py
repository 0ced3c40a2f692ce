"""A truncated signed distance field (TSDF) on Open3D's tensor ``VoxelBlockGrid``, meshed by marching cubes.

Each frame's depth is fused into the voxels within ``truncation_m`` of the surface it sees (KinectFusion's
running weighted average, in blocks of 16^3 voxels allocated where the depth is, so memory follows the surface, not
the room's volume); the mesh is the zero crossing of the voxels seen by at least ``min_views`` frames, and
connected pieces of fewer than ``min_island_triangles`` triangles are dropped (speckle of single noisy readings).

Open3D's CPU wheel (``open3d-cpu``) is the ``surface`` extra: ``pip install 'slamkit[surface]'``. The legacy
``ScalableTSDFVolume`` is not used: on the same frames it returned empty meshes on this project's machines.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from slamkit.plugin import CameraModel, ConfigError, PluginConfig, PluginRegistry, RGBDFrame, SurfaceFusion, SurfaceMesh, hookimpl

F64 = NDArray[np.float64]

#: voxels per block edge (Open3D's reconstruction system's choice)
BLOCK_RESOLUTION = 16
#: blocks the hash map starts with; it grows as the surface does
INITIAL_BLOCKS = 4096
#: depth quantum fused (Open3D fuses uint16 depth with uint8 colour): 1 mm, far below a consumer sensor's noise
DEPTH_SCALE = 1000.0


class TsdfConfig(PluginConfig):
    voxel_m: float = Field(0.01, ge=0.002, le=0.2, description="voxel edge length")
    truncation_m: float = Field(0.04, gt=0, description="distance from the surface within which voxels are fused")
    max_depth_m: float = Field(3.0, gt=0, description="depth readings beyond this are not fused (their noise grows "
                               "with the square of the depth)")
    min_views: int = Field(
        1, ge=1, description="a voxel is meshed once this many fused frames have seen it (fusing keyframes only, "
        "each place is seen by few)"
    )
    min_island_triangles: int = Field(200, ge=0, description="connected pieces of fewer triangles are dropped")
    threads: int = Field(
        1, ge=0, description="Open3D's threads (for the whole process): 1 leaves the other cores to tracking, which "
        "runs beside the fusion; 0 keeps Open3D's own choice (every core)"
    )

    @model_validator(mode="after")
    def _truncation_spans_voxels(self) -> TsdfConfig:
        if self.truncation_m < 2 * self.voxel_m:
            raise ValueError(f"truncation_m={self.truncation_m} must be at least two voxels (2 x voxel_m = "
                             f"{2 * self.voxel_m}) for marching cubes to find the surface")
        return self


class TsdfSurface(SurfaceFusion[TsdfConfig]):
    """TSDF fusion on Open3D's tensor VoxelBlockGrid (CPU), marching-cubes mesh, small islands removed."""

    name = "tsdf"

    def __init__(self, config: TsdfConfig | None = None) -> None:
        super().__init__(config)
        try:
            import open3d as o3d
        except ImportError as exc:
            raise ConfigError(f"surface.type=tsdf needs Open3D ({exc}): pip install 'slamkit[surface]' (the "
                              "open3d-cpu wheel), or --set surface=null") from None
        self.o3d = o3d
        if self.config.threads:
            o3d.utility.set_max_threads(self.config.threads)
        self._undistort: dict[CameraModel, tuple[Any, Any]] = {}
        self.reset()

    def reset(self) -> None:
        o3c = self.o3d.core
        self.grid = self.o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.uint16, o3c.uint16),
            attr_channels=[o3c.SizeVector([1]), o3c.SizeVector([1]), o3c.SizeVector([3])],
            voxel_size=self.config.voxel_m, block_resolution=BLOCK_RESOLUTION, block_count=INITIAL_BLOCKS,
            device=o3c.Device("CPU:0"))

    def integrate(self, frame: RGBDFrame, T_world_cam: F64) -> None:
        c, o3d = self.config, self.o3d
        depth = np.round(np.nan_to_num(frame.depth_m, nan=0.0, posinf=0.0) * DEPTH_SCALE)
        depth_mm = np.clip(depth, 0, 65535).astype(np.uint16)
        color = np.ascontiguousarray(frame.color[..., ::-1])  # Open3D's colour is RGB
        if frame.camera.has_distortion:  # the TSDF projects with a pinhole: the images are undistorted to it first
            mx, my = self._undistortion(frame.camera)
            # (nearest for depth: interpolating across an edge would make depth where there is none)
            depth_mm = np.asarray(cv2.remap(depth_mm, mx, my, cv2.INTER_NEAREST), np.uint16)
            color = np.asarray(cv2.remap(color, mx, my, cv2.INTER_LINEAR), np.uint8)
        K = o3d.core.Tensor(frame.camera.K, o3d.core.float64)
        extrinsic = o3d.core.Tensor(np.linalg.inv(T_world_cam), o3d.core.float64)
        d = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth_mm[..., None])))
        rgb = o3d.t.geometry.Image(o3d.core.Tensor(color))
        multiplier = c.truncation_m / c.voxel_m
        blocks = self.grid.compute_unique_block_coordinates(d, K, extrinsic, DEPTH_SCALE, c.max_depth_m, multiplier)
        self.grid.integrate(blocks, d, rgb, K, K, extrinsic, DEPTH_SCALE, c.max_depth_m, multiplier)

    def _undistortion(self, camera: CameraModel) -> tuple[Any, Any]:
        if camera not in self._undistort:
            self._undistort[camera] = cv2.initUndistortRectifyMap(
                camera.K, np.asarray(camera.distortion, np.float64), None, camera.K, (camera.width, camera.height),
                cv2.CV_32FC1)
        return self._undistort[camera]

    def mesh(self) -> SurfaceMesh:
        if self.grid.hashmap().size() == 0:
            return SurfaceMesh.empty()
        # (Open3D meshes voxels whose weight, the number of frames fused into them, is above the threshold)
        m = self.grid.extract_triangle_mesh(weight_threshold=self.config.min_views - 0.5)
        vertices = m.vertex.positions.numpy().astype(np.float32)
        if len(vertices) == 0:
            return SurfaceMesh.empty()
        triangles = m.triangle.indices.numpy().astype(np.int32)
        rgb = m.vertex.colors.numpy()
        rgb = rgb * 255.0 if rgb.max(initial=0.0) <= 1.0 else rgb  # (Open3D gives colours in 0..1)
        bgr = np.clip(np.round(rgb[:, ::-1]), 0, 255).astype(np.uint8)
        return without_islands(SurfaceMesh(vertices, triangles, bgr), self.config.min_island_triangles)

    def nbytes(self) -> int:
        bytes_per_voxel = 4 + 2 + 3 * 2  # tsdf float32, weight uint16, colour 3 x uint16
        return int(self.grid.hashmap().size()) * BLOCK_RESOLUTION**3 * bytes_per_voxel


def without_islands(mesh: SurfaceMesh, min_triangles: int) -> SurfaceMesh:
    """``mesh`` without its connected pieces (triangles sharing vertices) of fewer than ``min_triangles``
    triangles, and without the vertices no triangle uses any more."""
    tri = mesh.triangles
    if min_triangles <= 1 or len(tri) == 0:
        return mesh
    n = len(mesh.vertices)
    a, b = np.concatenate([tri[:, 0], tri[:, 1]]), np.concatenate([tri[:, 1], tri[:, 2]])
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    piece = label[tri[:, 0]]
    keep = np.bincount(piece)[piece] >= min_triangles
    tri = tri[keep]
    used = np.zeros(n, bool)
    used[tri.ravel()] = True
    new_index = np.cumsum(used) - 1
    return SurfaceMesh(mesh.vertices[used], new_index[tri].astype(np.int32), mesh.colors_bgr[used])


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(TsdfSurface)
