"""A point-to-point ICP variant built on slamkit's plugin kit: the shared ICP settings (so the frame is sampled
as every built-in variant samples it, rolling shutter undone), small-gicp's voxel grid, SciPy's k-d tree,
slamkit's Umeyama fit and information matrix."""

from dataclasses import dataclass

import numpy as np
import small_gicp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from slamkit.plugin import IcpSettings, Registration, RegistrationResult, RGBDFrame, icp_information, transform_points, umeyama

F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Cloud:
    points: F64
    tree: cKDTree


class AcmeIcp(Registration[IcpSettings, Cloud]):
    """Point-to-point ICP on voxel-downsampled clouds (an example third-party variant)."""

    name = "acme_icp"

    def prepare(self, frame: RGBDFrame) -> Cloud:
        pts = self.config.sample_points(frame).astype(np.float64)
        down = np.asarray(small_gicp.voxelgrid_sampling(pts, self.config.voxel_m, 1).points())[:, :3]
        return Cloud(down, cKDTree(down))

    def register(
        self, source: Cloud, target: Cloud, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        c = self.config
        T, converged, iterations = np.array(T_init, np.float64), False, 0
        while iterations < c.max_iterations and not converged:
            iterations += 1
            p = transform_points(T, source.points)
            d, j = target.tree.query(p, distance_upper_bound=c.max_correspondence_m)
            m = np.isfinite(d)
            if m.sum() < 30:
                return RegistrationResult.failed(f"only {int(m.sum())} correspondences", T)
            dT = umeyama(p[m], target.points[j[m]])
            T = dT @ T
            angle = np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1))
            converged = bool(np.linalg.norm(dT[:3, 3]) < c.translation_eps_m and angle < c.rotation_eps_rad)
        return self.evaluate(source, target, T, iterations, converged)

    def evaluate(self, source: Cloud, target: Cloud, T_target_source: F64, iterations: int = 0,
                 converged: bool = True) -> RegistrationResult:
        d, _ = target.tree.query(transform_points(T_target_source, source.points),
                                 distance_upper_bound=self.config.max_correspondence_m)
        m = np.isfinite(d)
        if m.sum() < 30:
            return RegistrationResult.failed("no overlap", T_target_source)
        rmse = float(np.sqrt(np.mean(d[m] ** 2)))
        info = icp_information(source.points[m], None, rmse)
        return RegistrationResult(T_target_source, float(m.mean()), rmse, iterations, converged, info)
