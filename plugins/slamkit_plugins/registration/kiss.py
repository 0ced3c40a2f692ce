"""KISS-ICP's voxel hash map and robust point-to-point registration, at indoor scale."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import RegistrationResult, RGBDFrame

from .dense import DenseIcp, IcpConfig, PreparedFrame

__all__ = ["KissConfig", "KissIcp"]

F64 = NDArray[np.float64]


class KissConfig(IcpConfig):
    max_points_per_voxel: int = Field(20, ge=1, description="points kept per voxel of the hash map")
    map_voxel_m: float = Field(0.05, gt=0, description="voxel size of KISS-ICP's hash map")
    kernel_m: float = Field(0.01, gt=0, description="Geman-McClure kernel scale of KISS-ICP (metres)")
    convergence: float = Field(1e-4, gt=0, description="KISS-ICP convergence criterion")


class KissIcp(DenseIcp[KissConfig]):
    """KISS-ICP adapter: its voxel hash map and robust point-to-point registration, indoor defaults."""

    name = "kiss_icp"

    def __init__(self, config: KissConfig | None = None) -> None:
        super().__init__(config)
        from kiss_icp.registration import Registration as KissRegistration

        c = self.config
        self._reg: Any = KissRegistration(c.max_iterations, c.convergence, c.threads)

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        from kiss_icp.mapping import VoxelHashMap

        c = self.config
        prepared = super().prepare(frame)
        vmap = VoxelHashMap(c.map_voxel_m, c.max_depth_m * 2, c.max_points_per_voxel)
        vmap.add_points(prepared.finest.points)
        prepared.extra["map"] = vmap
        return prepared

    def register(
        self, source: PreparedFrame, target: PreparedFrame, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        c = self.config
        T = self._initial(T_init)
        if (too_few := self._too_few_points(source, target, T)) is not None:
            return too_few
        T = np.asarray(
            self._reg.align_points_to_map(source.finest.points, target.extra["map"], T, c.max_correspondence_m, c.kernel_m)
        )
        # KISS-ICP does not report iterations or convergence; its own criterion decides when it stops
        return self._evaluate(source.finest, target.finest, T, 0, True)
