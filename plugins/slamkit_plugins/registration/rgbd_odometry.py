"""OpenCV's dense RGB-D odometry (photometric and geometric), scored like the ICP variants."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import CameraModel, RegistrationResult, RGBDFrame

from .dense import DenseIcp, IcpConfig, PreparedFrame

__all__ = ["RgbdOdometry", "RgbdOdometryConfig"]

F64 = NDArray[np.float64]


class RgbdOdometryConfig(IcpConfig):
    kind: Literal["rgb_depth", "rgb", "depth"] = Field(
        "rgb_depth", description="photometric + geometric (rgb_depth), photometric only (rgb), geometric only (depth)"
    )
    iterations: list[int] = Field([7, 7, 7, 10], description="iterations per pyramid level, coarse last")


class RgbdOdometry(DenseIcp[RgbdOdometryConfig]):
    """Photometric (+ geometric) RGB-D odometry: OpenCV's dense intensity and depth alignment (Steinbruecker
    et al. 2011, with the ICP term of KinectFusion), scored on the same dense clouds as the ICP variants.

    OpenCV's solver does not take an initial guess; it searches a coarse-to-fine pyramid from identity.
    """

    name = "rgbd_odometry"
    _KINDS = {"rgb_depth": "OdometryType_RGB_DEPTH", "rgb": "OdometryType_RGB", "depth": "OdometryType_DEPTH"}

    def __init__(self, config: RgbdOdometryConfig | None = None) -> None:
        super().__init__(config)
        self._odometry: dict[CameraModel, Any] = {}

    def _solver(self, camera: CameraModel) -> Any:
        import cv2

        c = self.config
        if camera not in self._odometry:
            s = cv2.OdometrySettings()
            s.setCameraMatrix(camera.K.astype(np.float32))  # OpenCV wants float32 here
            s.setMinDepth(c.min_depth_m)
            s.setMaxDepth(c.max_depth_m)
            s.setIterCounts(np.asarray(c.iterations, np.int32).reshape(-1, 1))
            self._odometry[camera] = cv2.Odometry(getattr(cv2, self._KINDS[c.kind]), s, cv2.OdometryAlgoType_COMMON)
        return self._odometry[camera]

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        import cv2

        prepared = super().prepare(frame)
        odo_frame = cv2.OdometryFrame(frame.depth_m.astype(np.float32), frame.gray)  # depth in metres, float32
        self._solver(frame.camera).prepareFrame(odo_frame)
        prepared.extra.update(odometry_frame=odo_frame, camera=frame.camera)
        return prepared

    def register(
        self, source: PreparedFrame, target: PreparedFrame, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        if (too_few := self._too_few_points(source, target, T_init)) is not None:
            return too_few
        ok, Rt = self._solver(target.extra["camera"]).compute(target.extra["odometry_frame"], source.extra["odometry_frame"])
        if not ok:
            return RegistrationResult.failed("OpenCV RGB-D odometry did not converge", T_init)
        T = np.linalg.inv(np.asarray(Rt, dtype=np.float64))  # compute(target, source) gives T_source_target
        return self._evaluate(source.finest, target.finest, T, int(sum(self.config.iterations)), True)
