"""small-gicp's GICP, VGICP, ICP and PLANE_ICP behind slamkit's registration interface, at indoor scale."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import RegistrationResult, RGBDFrame

from .dense import DenseIcp, IcpConfig, Level, PreparedFrame

__all__ = ["GicpConfig", "SmallGicp"]

F64 = NDArray[np.float64]


class GicpConfig(IcpConfig):
    method: Literal["GICP", "VGICP", "ICP", "PLANE_ICP"] = Field("GICP", description="small-gicp's registration type")
    num_neighbors: int = Field(10, ge=5, description="neighbours for covariance estimation")
    vgicp_voxel_m: float = Field(0.05, gt=0, description="voxel size of the VGICP map")


class SmallGicp(DenseIcp[GicpConfig]):
    """small-gicp adapter (GICP, VGICP, ICP, PLANE_ICP) with indoor-scale defaults."""

    name = "gicp"

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        """Everything in small-gicp's C++: voxel downsampling, k-d tree, normals and covariances (the normals
        also serve the degeneracy check)."""
        import small_gicp

        pts = self.config.sample_points(frame)
        prepared = PreparedFrame([])
        for k, voxel in enumerate(self._voxels()):
            # the voxel grid on one thread: in parallel it orders its points differently run to run, and runs of
            # the same input then differ by tens of micrometres; the per-point covariances are parallel-safe
            cloud = small_gicp.voxelgrid_sampling(pts.astype(np.float64), voxel, 1)
            native = self._native(cloud)
            prepared.levels.append(Level(voxel, np.asarray(cloud.points())[:, :3], np.asarray(cloud.normals())[:, :3],
                                         native_tree=native["tree"]))
            prepared.extra[f"level{k}"] = native
        return prepared

    def _native(self, cloud: Any) -> dict[str, Any]:
        """small-gicp's k-d tree, normals and covariances of a cloud."""
        import small_gicp

        c = self.config
        tree = small_gicp.KdTree(cloud, c.threads)
        small_gicp.estimate_normals_covariances(cloud, tree, c.num_neighbors, c.threads)
        return {"cloud": cloud, "tree": tree}

    def _level(self, prepared: PreparedFrame, k: int) -> dict[str, Any]:
        """Level ``k``'s small-gicp structures, rebuilt if ``release`` gave them back: from the same points in
        the same order, so the same tree, covariances and results. A whole new entry is put in place, so a thread
        that holds the old one is not disturbed."""
        native: dict[str, Any] = prepared.extra.get(f"level{k}") or {}
        if "cloud" not in native:
            import small_gicp

            native = self._native(small_gicp.PointCloud(prepared.levels[k].points))
            prepared.levels[k].native_tree = native["tree"]
            prepared.extra[f"level{k}"] = native
        return native

    def release(self, prepared: PreparedFrame) -> None:
        """Keep the points and normals (a few floats a point); the cloud with its covariances, its k-d tree and the
        VGICP voxel map (most of the memory) are rebuilt when the keyframe is used again."""
        for k, level in enumerate(prepared.levels):
            prepared.extra[f"level{k}"] = {}
            level.native_tree = None  # a thread evaluating meanwhile searches a SciPy tree: the same neighbours

    def evaluate(self, source: PreparedFrame, target: PreparedFrame, T_target_source: F64) -> RegistrationResult:
        self._level(target, len(target.levels) - 1)  # the evaluation searches the target's finest tree
        return super().evaluate(source, target, T_target_source)

    def register(
        self, source: PreparedFrame, target: PreparedFrame, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        import small_gicp

        c = self.config
        T = self._initial(T_init)
        if (too_few := self._too_few_points(source, target, T)) is not None:
            return too_few
        iterations, converged = 0, False
        for k, level in enumerate(source.levels):
            s, t = self._level(source, k), self._level(target, k)
            kwargs: dict[str, Any] = dict(
                init_T_target_source=T,
                registration_type=c.method,
                max_correspondence_distance=self._corr_distance(level.voxel),
                num_threads=c.threads,
                max_iterations=c.max_iterations,
                rotation_epsilon=c.rotation_eps_rad,
                translation_epsilon=c.translation_eps_m,
            )
            if c.method == "VGICP":  # the voxel-map overload takes no registration_type
                kwargs.pop("registration_type")
                res = small_gicp.align(self._voxelmap(t, level.voxel), s["cloud"], **kwargs)
            else:
                res = small_gicp.align(t["cloud"], s["cloud"], t["tree"], **kwargs)
            T = np.asarray(res.T_target_source)
            iterations += int(res.iterations)
            converged = bool(res.converged)
        return self._evaluate(source.finest, target.finest, T, iterations, converged)

    def _voxelmap(self, level: dict[str, Any], voxel: float) -> Any:
        """The target's Gaussian voxel map, built the first time the frame is a target (a keyframe), not
        for every frame. Should the tracker and the mapper's verifier both meet a new keyframe at once, each
        builds the same map and one is kept: wasted work, never a wrong result."""
        import small_gicp

        if "voxelmap" not in level:
            vmap = small_gicp.GaussianVoxelMap(max(self.config.vgicp_voxel_m, voxel))
            vmap.insert(level["cloud"])
            level["voxelmap"] = vmap
        return level["voxelmap"]
