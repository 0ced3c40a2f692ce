"""Bundle adjustment in GTSAM: keyframe poses and landmarks from the landmarks' pixels and measured depth, beside
the keyframes' relative-pose edges.

An RGB-D observation is a pixel and a depth. As in ORB-SLAM2's RGB-D mode, the depth becomes the pixel of a
virtual right camera of a stereo pair (``u_right = u - fx b / z``), so that each observation is two projection
factors: the left camera's and the right camera's, a baseline ``b`` to the right. The baseline is chosen so that
one pixel of error on the right camera is the sensor's depth error, ``depth_sigma_1m_m z^2``: the depth is weighed
as the sensor measures it. Both factors go into the graph in one call per keyframe
(``gtsam.utilities.insertProjectionFactors``), with a Huber kernel.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import BundleAdjuster, BundleProblem, BundleSolution, PluginRegistry, RegistrationError, hookimpl

from .backends import EdgeNoiseConfig, edge_noise

F64 = NDArray[np.float64]

#: landmark keys start here (pose keys are keyframe ids): GTSAM takes the keys of a batch as float64, exact below 2^53
LANDMARK_KEY = 1 << 40
#: a held keyframe's prior: a constrained noise model would make GTSAM eliminate by QR, ten times slower here
HELD_SIGMA = 1e-6
#: chi-square of 2 degrees of freedom at 95 %: an observation whose left or right error is beyond it is an outlier
CHI2_2DOF = 5.991


class GtsamBundleConfig(EdgeNoiseConfig):
    pixel_sigma_px: float = Field(1.0, gt=0, description="keypoint position noise, pixels")
    depth_sigma_1m_m: float = Field(
        0.005, gt=0, description="depth noise at 1 m, growing with the square of the depth (the Kinect's 2 mm, "
        "with room for its calibration error)"
    )
    pixel_robust_k: float = Field(
        2.45, gt=0, description="Huber kernel width of the landmark factors, in sigmas (the 95 % chi-square gate)"
    )
    local_iterations: int = Field(8, ge=1, description="Levenberg-Marquardt iterations of a local adjustment")
    global_iterations: int = Field(50, ge=1, description="... of the global adjustment at the end of a run")
    edges: bool = Field(True, description="hold the keyframes' relative-pose edges (ICP, loops) beside the landmarks")


class GtsamBundle(BundleAdjuster[GtsamBundleConfig]):
    """GTSAM bundle adjustment: projection factors with the measured depth, Huber kernels, the graph's edges.

    Each observation is a virtual stereo pair (ORB-SLAM2's RGB-D form), solved by Levenberg-Marquardt."""

    name = "gtsam"

    def __init__(self, config: GtsamBundleConfig | None = None) -> None:
        super().__init__(config)
        import gtsam

        self.gtsam = gtsam

    def adjust(self, problem: BundleProblem, *, final: bool) -> BundleSolution:
        gtsam, c = self.gtsam, self.config
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for k, T in problem.poses.items():
            pose = gtsam.Pose3(np.asarray(T, dtype=float))
            values.insert(k, pose)
            if k in problem.fixed:
                graph.add(gtsam.PriorFactorPose3(k, pose, gtsam.noiseModel.Isotropic.Sigma(6, HELD_SIGMA)))
        used = np.unique(problem.obs_point)
        for j, p in zip(used, problem.points[used]):  # GTSAM's Python API inserts values one at a time
            values.insert(LANDMARK_KEY + int(j), np.asarray(p, dtype=float))
        batches = self._landmark_factors(graph, problem)
        if c.edges:
            for a, b, T_a_b, information, kind in problem.edges:
                graph.add(gtsam.BetweenFactorPose3(a, b, gtsam.Pose3(np.asarray(T_a_b, dtype=float)),
                                                   edge_noise(gtsam, information, kind, c)))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(c.global_iterations if final else c.local_iterations)
        initial = graph.error(values)
        try:
            optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
            result = optimizer.optimize()
        except RuntimeError as exc:  # an indeterminate system: a keyframe without enough observations
            first = next((line for line in str(exc).splitlines() if line.strip()), "")
            raise RegistrationError(f"bundle adjustment failed: {first.strip()}") from None
        points = np.array(problem.points, dtype=float, copy=True)
        points[used] = gtsam.utilities.extractPoint3(result)
        errors = gtsam.utilities.reprojectionErrors(graph, result)  # 2 x (left, right) of every keyframe, in order
        return BundleSolution(
            poses={k: result.atPose3(k).matrix() for k in problem.poses}, points=points,
            inliers=self._inliers(problem, np.asarray(errors), batches), initial_error=float(initial),
            final_error=float(graph.error(result)), iterations=int(optimizer.iterations()),
        )

    def _baseline(self, fx: float) -> float:
        """The virtual stereo baseline: one pixel on the right camera is depth_sigma_1m_m z^2 of depth."""
        return self.config.pixel_sigma_px / (fx * self.config.depth_sigma_1m_m)

    def _landmark_factors(self, graph: Any, problem: BundleProblem) -> list[NDArray[np.int64]]:
        """Two projection factors per observation, in batches of one keyframe and one scale level; returns the
        observations of each batch, in the graph's order."""
        gtsam, c, cam = self.gtsam, self.config, problem.camera
        K = gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)
        b = self._baseline(cam.fx)
        right = gtsam.Pose3(gtsam.Rot3(), np.array([b, 0.0, 0.0]))
        keys = (LANDMARK_KEY + problem.obs_point).astype(np.float64)
        uv, z = problem.obs_uv, problem.obs_depth
        uv_right = np.column_stack([uv[:, 0] - cam.fx * b / z, uv[:, 1]])
        sigma = self._sigmas(problem)
        huber = gtsam.noiseModel.mEstimator.Huber.Create(c.pixel_robust_k)
        batches = self._batches(problem)
        for idx in batches:
            model = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(2, float(sigma[idx[0]])))
            for Z, body in ((uv, gtsam.Pose3()), (uv_right, right)):
                gtsam.utilities.insertProjectionFactors(graph, int(problem.obs_kf[idx[0]]), keys[idx],
                                                        np.ascontiguousarray(Z[idx].T), model, K, body)
        return batches

    @staticmethod
    def _batches(problem: BundleProblem) -> list[NDArray[np.int64]]:
        """The observations grouped by keyframe, then by scale level (each group in the problem's order)."""
        level = np.zeros(len(problem), np.int8) if problem.obs_level is None else problem.obs_level
        order = np.lexsort((level, problem.obs_kf))
        cuts = np.flatnonzero((np.diff(problem.obs_kf[order]) != 0) | (np.diff(level[order]) != 0)) + 1
        return [b for b in np.split(order, cuts) if len(b)]

    def _sigmas(self, problem: BundleProblem) -> F64:
        """Each observation's pixel noise: the finest keypoints' times 2 ** (level / 2)."""
        level = np.zeros(len(problem)) if problem.obs_level is None else problem.obs_level.astype(np.float64)
        return np.asarray(self.config.pixel_sigma_px * 2.0 ** (level / 2))

    def _inliers(self, problem: BundleProblem, errors: F64, batches: list[NDArray[np.int64]]) -> NDArray[np.bool_]:
        """Per observation (in the problem's order): both its errors within the chi-square gate."""
        chi2 = (errors ** 2).sum(axis=0)
        gate = CHI2_2DOF * self._sigmas(problem) ** 2
        ok = np.zeros(len(problem), bool)
        at = 0
        for idx in batches:  # the graph holds each batch's left factors, then its right ones
            n = len(idx)
            ok[idx] = (chi2[at:at + n] < gate[idx]) & (chi2[at + n:at + 2 * n] < gate[idx])
            at += 2 * n
        return ok


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(GtsamBundle)
