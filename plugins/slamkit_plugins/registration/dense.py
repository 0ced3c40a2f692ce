"""The machinery every built-in ICP variant shares, and the thesis's nearest-neighbour variants.

Every variant prepares a frame the same way (back-projection of the organized depth image, depth range,
voxel downsampling, normals from the organized image where the variant needs them), starts from the
feature-based estimate it is given (the thesis's point), and reports its result through the same
evaluation (fitness, RMSE and information matrix from k-d tree correspondences), so their figures compare.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial import cKDTree

from slamkit.plugin import (
    IcpSettings,
    Registration,
    RegistrationResult,
    RGBDFrame,
    icp_information,
    organized_normals,
    organized_points,
    se3_from_vector,
    transform_points,
    umeyama,
    voxel_downsample,
)

__all__ = ["DenseIcp", "IcpConfig", "Level", "PointToPlane", "PointToPointKdTree", "PointToPointMatched",
           "PointToPointRandom", "PreparedFrame"]

F64 = NDArray[np.float64]
MIN_POINTS = 30
#: one ICP step from correspondences: (source points moved by the current T, target points, target normals or
#: None, distances) -> the update applied on the left
Step = Callable[[F64, F64, F64 | None, F64], F64]
#: what an alignment returns: (T, iterations, converged, failure reason or '')
Aligned = tuple[F64, int, bool, str]


class IcpConfig(IcpSettings):
    schedule: list[float] | None = Field(
        None, description="coarse-to-fine voxel sizes, e.g. [0.08, 0.04, 0.02]; correspondence distance scales"
    )
    use_initial_guess: bool = Field(True, description="start from the feature estimate (else identity)")
    threads: int = Field(2, ge=1, description="threads for neighbour search")
    min_constraint: float = Field(
        0.01, ge=0, description="reject as degenerate when the weakest normal direction has less than this share"
    )


@dataclass
class Level:
    voxel: float
    points: F64
    normals: F64 | None
    _tree: cKDTree | None = None
    #: a C++ k-d tree of the points already built by the plugin (small-gicp), used for the evaluation
    native_tree: Any = None

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def nearest(self, query: F64, max_d: float, threads: int) -> tuple[F64, NDArray[np.intp]]:
        """Distance to and index of each query point's nearest point (inf beyond ``max_d``)."""
        if self.native_tree is not None:
            j, d2 = self.native_tree.batch_nearest_neighbor_search(query, num_threads=threads)
            d = np.sqrt(np.asarray(d2, np.float64))
            d[d > max_d] = np.inf
            return d, np.asarray(j, np.intp)
        dist, idx = self.tree.query(query, distance_upper_bound=max_d, workers=threads)
        return np.asarray(dist, np.float64), np.asarray(idx, np.intp)


@dataclass
class PreparedFrame:
    """A frame ready for ICP: one downsampled cloud per schedule level (coarse to fine)."""

    levels: list[Level]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def finest(self) -> Level:
        return self.levels[-1]


IC = TypeVar("IC", bound=IcpConfig)


class DenseIcp(Registration[IC, PreparedFrame]):
    """Shared machinery of the ICP variants; subclasses implement ``_align``."""

    def _too_few_points(self, source: PreparedFrame, target: PreparedFrame, T: F64) -> RegistrationResult | None:
        n_s, n_t = len(source.finest.points), len(target.finest.points)
        if n_s < MIN_POINTS or n_t < MIN_POINTS:
            return RegistrationResult.failed(f"too few points for {self.name} ({n_s} source, {n_t} target)", T)
        return None

    def _initial(self, T_init: F64) -> F64:
        T = np.asarray(T_init, dtype=np.float64)
        if not self.config.use_initial_guess or T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return np.eye(4)
        start: F64 = T.copy()
        return start

    def _voxels(self) -> list[float]:
        return list(self.config.schedule) if self.config.schedule else [self.config.voxel_m]

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        c = self.config
        # normals from the organized image (every variant gets them: point-to-plane uses them, and the
        # degeneracy check of every variant needs them)
        img = organized_points(frame, c.stride_for(frame.camera))
        z = img[..., 2]
        normals_img = organized_normals(img)
        ok = np.isfinite(normals_img).all(axis=2) & (z > c.min_depth_m) & (z < c.max_depth_m)
        pts, normals = img[ok], normals_img[ok]
        levels = []
        for voxel in self._voxels():
            p, n = voxel_downsample(pts, voxel, normals)
            levels.append(Level(voxel, p, n))
        return PreparedFrame(levels)

    def _corr_distance(self, voxel: float) -> float:
        c = self.config
        if c.schedule and c.voxel_m > 0:
            return c.max_correspondence_m * max(voxel / min(c.schedule), 1.0)
        return c.max_correspondence_m

    def register(
        self, source: PreparedFrame, target: PreparedFrame, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        T = self._initial(T_init)
        if (too_few := self._too_few_points(source, target, T)) is not None:
            return too_few
        total_it = 0
        converged = False
        for k, (src, tgt) in enumerate(zip(source.levels, target.levels)):
            T, it, converged, why = self._align(src, tgt, T, self._corr_distance(src.voxel), correspondences, k)
            total_it += it
            if why:
                return RegistrationResult.failed(why, T)
        return self._evaluate(source.finest, target.finest, T, total_it, converged)

    def evaluate(self, source: PreparedFrame, target: PreparedFrame, T_target_source: F64) -> RegistrationResult:
        return self._evaluate(source.finest, target.finest, np.asarray(T_target_source, dtype=np.float64), 0, True)

    def _evaluate(self, src: Level, tgt: Level, T: F64, iterations: int, converged: bool) -> RegistrationResult:
        if not np.all(np.isfinite(T)):
            return RegistrationResult.failed("diverged (non-finite transform)")
        max_d = self.config.max_correspondence_m
        p = transform_points(T, src.points)
        d, j = tgt.nearest(p, max_d, self.config.threads)
        m = np.isfinite(d)
        fitness = float(m.mean())
        if m.sum() < MIN_POINTS:
            return RegistrationResult(T, fitness, float("nan"), iterations, False, np.zeros((6, 6)),
                                      f"only {int(m.sum())} points overlap within {max_d} m")
        rmse = float(np.sqrt(np.mean(d[m] ** 2)))
        normals = tgt.normals[j[m]] if tgt.normals is not None else None
        info = icp_information(src.points[m], None if normals is None else normals @ T[:3, :3], rmse)
        if normals is not None:
            # translation along a direction no surface normal faces is unobservable (a plane, a corridor)
            ev = np.linalg.eigvalsh(normals.T @ normals / len(normals))
            if ev[0] < self.config.min_constraint * ev[-1]:
                return RegistrationResult(T, fitness, rmse, iterations, False, info,
                                          f"degenerate geometry: translation unconstrained (normal spread {ev[0]:.1e})")
        return RegistrationResult(T, fitness, rmse, iterations, converged, info)

    def _small_step(self, dT: F64) -> bool:
        c = self.config
        angle = np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1))
        return bool(np.linalg.norm(dT[:3, 3]) < c.translation_eps_m and angle < c.rotation_eps_rad)

    def _align(self, src: Level, tgt: Level, T: F64, max_d: float, corr: tuple[F64, F64] | None, level: int) -> Aligned:
        """Iterate from ``T``; returns (T, iterations, converged, failure reason or '')."""
        raise NotImplementedError

    # -- the iteration shared by the nearest-neighbour variants -------------------------------------------
    def _nn_loop(self, src_pts: F64, tgt: Level, T: F64, max_d: float, step: Step) -> Aligned:
        for it in range(1, self.config.max_iterations + 1):
            p = transform_points(T, src_pts)
            d, j = tgt.tree.query(p, distance_upper_bound=max_d, workers=self.config.threads)
            m = np.isfinite(d)
            if m.sum() < MIN_POINTS:
                return T, it, False, f"only {int(m.sum())} correspondences within {max_d:.3f} m"
            dT = step(p[m], tgt.points[j[m]], None if tgt.normals is None else tgt.normals[j[m]], d[m])
            T = dT @ T
            if self._small_step(dT):
                return T, it, True, ""
        return T, self.config.max_iterations, False, ""


def point_to_plane_step(p: F64, q: F64, n: F64, w: F64 | None = None) -> F64:
    """One linearized point-to-plane least-squares step (Chen-Medioni / Low 2004)."""
    A = np.concatenate([np.cross(p, n), n], axis=1)
    r = np.einsum("ij,ij->i", p - q, n)
    if w is not None:
        Aw = A * w[:, None]
        H, g = Aw.T @ A, Aw.T @ r
    else:
        H, g = A.T @ A, A.T @ r
    try:
        x = np.linalg.solve(H + 1e-9 * np.eye(6), -g)
    except np.linalg.LinAlgError:
        return np.eye(4)
    return se3_from_vector(x)


def _umeyama_step(p: F64, q: F64, n: F64 | None, d: F64) -> F64:
    return umeyama(p, q)


def _plane_step(p: F64, q: F64, n: F64 | None, d: F64) -> F64:
    assert n is not None  # every prepared level has normals
    return point_to_plane_step(p, q, n)


# -- the variants ----------------------------------------------------------------------------------------
class PointToPointKdTree(DenseIcp[IcpConfig]):
    """Point-to-point ICP with k-d tree nearest neighbours (scipy cKDTree), closed-form Umeyama steps."""

    name = "point_to_point_kdtree"

    def _align(self, src: Level, tgt: Level, T: F64, max_d: float, corr: tuple[F64, F64] | None, level: int) -> Aligned:
        return self._nn_loop(src.points, tgt, T, max_d, _umeyama_step)


class PointToPlane(DenseIcp[IcpConfig]):
    """Point-to-plane ICP with target normals from the organized depth image."""

    name = "point_to_plane"

    def _align(self, src: Level, tgt: Level, T: F64, max_d: float, corr: tuple[F64, F64] | None, level: int) -> Aligned:
        return self._nn_loop(src.points, tgt, T, max_d, _plane_step)


class RandomConfig(IcpConfig):
    source_samples: int = Field(1000, ge=10, description="random source points per iteration")
    target_samples: int = Field(3000, ge=10, description="random target points searched by brute force")
    seed: int = Field(0, description="random sampling seed")


class PointToPointRandom(DenseIcp[RandomConfig]):
    """The thesis's standard ICP with random points: random subsets, brute-force nearest neighbours."""

    name = "point_to_point_random"

    def _align(self, src: Level, tgt: Level, T: F64, max_d: float, corr: tuple[F64, F64] | None, level: int) -> Aligned:
        c = self.config
        rng = np.random.default_rng(c.seed)
        tsub = tgt.points[rng.choice(len(tgt.points), min(c.target_samples, len(tgt.points)), replace=False)]
        tsq = np.einsum("ij,ij->i", tsub, tsub)
        # one random source subset per alignment (Rusinkiewicz & Levoy 2001): resampling every iteration
        # makes the update jitter so it never meets the convergence thresholds
        s = src.points[rng.choice(len(src.points), min(c.source_samples, len(src.points)), replace=False)]
        for it in range(1, c.max_iterations + 1):
            p = transform_points(T, s)
            d2 = np.einsum("ij,ij->i", p, p)[:, None] - 2.0 * p @ tsub.T + tsq[None, :]
            j = np.argmin(d2, axis=1)
            dist = np.sqrt(np.maximum(d2[np.arange(len(p)), j], 0))
            m = dist < max_d
            if m.sum() < MIN_POINTS:
                return T, it, False, f"only {int(m.sum())} correspondences within {max_d:.3f} m"
            dT = umeyama(p[m], tsub[j[m]])
            T = dT @ T
            if self._small_step(dT):
                return T, it, True, ""
        return T, c.max_iterations, False, ""


class PointToPointMatched(DenseIcp[IcpConfig]):
    """The thesis's standard ICP with matched points: ICP over the feature-matched 3D points only."""

    name = "point_to_point_matched"

    def register(
        self, source: PreparedFrame, target: PreparedFrame, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        if correspondences is None or len(correspondences[0]) < 3:
            return RegistrationResult.failed("no feature correspondences to run matched-point ICP on", T_init)
        src_pts, tgt_pts = correspondences
        ok = np.isfinite(src_pts).all(1) & np.isfinite(tgt_pts).all(1)
        src_pts, tgt_pts = src_pts[ok], tgt_pts[ok]
        if len(src_pts) < 3:
            return RegistrationResult.failed("fewer than 3 matched points with depth", T_init)
        T, it, converged, why = self._sparse_loop(src_pts, Level(0.0, tgt_pts, None), self._initial(T_init))
        if why:
            return RegistrationResult.failed(why, T)
        return self._evaluate(source.finest, target.finest, T, it, converged)

    def _sparse_loop(self, src: F64, tgt: Level, T: F64) -> Aligned:
        max_d = self.config.max_correspondence_m
        for it in range(1, self.config.max_iterations + 1):
            p = transform_points(T, src)
            d, j = tgt.tree.query(p, distance_upper_bound=max_d)
            m = np.isfinite(d)
            if m.sum() < 3:
                return T, it, False, f"only {int(m.sum())} matched points within {max_d:.3f} m"
            dT = umeyama(p[m], tgt.points[j[m]])
            T = dT @ T
            if self._small_step(dT):
                return T, it, True, ""
        return T, self.config.max_iterations, False, ""
