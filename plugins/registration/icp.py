"""ICP variants behind one interface: the thesis's family plus small-gicp and KISS-ICP adapters.

Every variant prepares a frame the same way (back-projection of the organized depth image, depth range,
voxel downsampling, normals from the organized image where the variant needs them), starts from the
feature-based estimate it is given (the thesis's point), and reports its result through the same
evaluation (fitness, RMSE and information matrix from k-d tree correspondences), so their figures compare.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial import cKDTree

from slamkit import PluginConfig, Registration, RegistrationResult, RGBDFrame, hookimpl
from slamkit.geometry import (
    frame_points,
    organized_normals,
    organized_points,
    se3_exp,
    transform_points,
    umeyama,
    voxel_downsample,
)

F64 = NDArray[np.float64]
MIN_POINTS = 30
#: the image width at which ``pixel_stride`` is given (the Kinect's VGA)
REFERENCE_WIDTH = 640


class IcpConfig(PluginConfig):
    max_iterations: int = Field(30, ge=1, description="iterations per level")
    max_correspondence_m: float = Field(0.05, gt=0, description="max point distance of a correspondence")
    voxel_m: float = Field(0.02, ge=0, description="voxel size of the downsampled clouds (0: none)")
    schedule: list[float] | None = Field(
        None, description="coarse-to-fine voxel sizes, e.g. [0.08, 0.04, 0.02]; correspondence distance scales"
    )
    pixel_stride: int = Field(
        2, ge=1, description="use every n-th pixel of a 640-pixel-wide image before voxel downsampling; scaled with "
        "the image width (at 320 pixels every round(n/2)-th, at least every pixel), so the sampling on the scene "
        "does not depend on the resolution"
    )
    min_depth_m: float = Field(0.3, ge=0)
    max_depth_m: float = Field(4.0, gt=0)
    translation_eps_m: float = Field(1e-5, gt=0, description="converged when the update moves less")
    rotation_eps_rad: float = Field(1e-5, gt=0, description="... and turns less than this")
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
        d, j = self.tree.query(query, distance_upper_bound=max_d, workers=threads)
        return d, j


@dataclass
class PreparedFrame:
    """A frame ready for ICP: one downsampled cloud per schedule level (coarse to fine)."""

    levels: list[Level]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def finest(self) -> Level:
        return self.levels[-1]


def _information(src: F64, normals: F64 | None, sigma: float) -> F64:
    """Gauss-Newton information (rotation, translation order) of the final correspondences, for a perturbation
    of T_target_source on the right (in the source frame, as GTSAM's Pose3 and its BetweenFactor take it):
    ``src`` are the source points in the source frame, ``normals`` the target normals rotated into it."""
    if len(src) == 0:
        return np.zeros((6, 6))
    if normals is not None:
        # r = n . (T exp(xi) p - q): dr/dw = p x (R^T n), dr/dv = R^T n
        A = np.concatenate([np.cross(src, normals), normals], axis=1)
        H = A.T @ A
    else:
        # r = T exp(xi) p - q: dr/dw = -R [p]x, dr/dv = R, and R drops out of J^T J
        sx = np.zeros((len(src), 3, 3))
        sx[:, 0, 1], sx[:, 0, 2], sx[:, 1, 2] = -src[:, 2], src[:, 1], -src[:, 0]
        sx[:, 1, 0], sx[:, 2, 0], sx[:, 2, 1] = src[:, 2], -src[:, 1], src[:, 0]
        J = np.concatenate([-sx, np.broadcast_to(np.eye(3), (len(src), 3, 3))], axis=2)
        H = np.einsum("nki,nkj->ij", J, J)
    return H / max(sigma, 1e-3) ** 2


class DenseIcp(Registration):
    """Shared machinery of the ICP variants; subclasses implement :meth:`_align`."""

    Config: ClassVar[type[PluginConfig]] = IcpConfig

    @property
    def cfg(self) -> IcpConfig:
        return self.config  # type: ignore[return-value]

    def _too_few_points(self, source: PreparedFrame, target: PreparedFrame, T: F64) -> RegistrationResult | None:
        n_s, n_t = len(source.finest.points), len(target.finest.points)
        if n_s < MIN_POINTS or n_t < MIN_POINTS:
            return RegistrationResult.failed(f"too few points for {self.name} ({n_s} source, {n_t} target)", T)
        return None

    def _stride(self, frame: RGBDFrame) -> int:
        return max(1, int(self.cfg.pixel_stride * frame.camera.width / REFERENCE_WIDTH + 0.5))

    def _initial(self, T_init: F64) -> F64:
        T = np.asarray(T_init, dtype=np.float64)
        if not self.cfg.use_initial_guess or T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return np.eye(4)
        return T.copy()

    def _voxels(self) -> list[float]:
        return list(self.cfg.schedule) if self.cfg.schedule else [self.cfg.voxel_m]

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        c = self.cfg
        # normals from the organized image (every variant gets them: point-to-plane uses them, and the
        # degeneracy check of every variant needs them)
        img = organized_points(frame, self._stride(frame))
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
        c = self.cfg
        if c.schedule and c.voxel_m > 0:
            return c.max_correspondence_m * max(voxel / min(c.schedule), 1.0)
        return c.max_correspondence_m

    def register(
        self,
        source: PreparedFrame,
        target: PreparedFrame,
        T_init: F64,
        correspondences: tuple[F64, F64] | None = None,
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
        max_d = self.cfg.max_correspondence_m
        p = transform_points(T, src.points)
        d, j = tgt.nearest(p, max_d, self.cfg.threads)
        m = np.isfinite(d)
        fitness = float(m.mean())
        if m.sum() < MIN_POINTS:
            return RegistrationResult(T, fitness, float("nan"), iterations, False, np.zeros((6, 6)),
                                      f"only {int(m.sum())} points overlap within {max_d} m")
        rmse = float(np.sqrt(np.mean(d[m] ** 2)))
        normals = tgt.normals[j[m]] if tgt.normals is not None else None
        info = _information(src.points[m], None if normals is None else normals @ T[:3, :3], rmse)
        if normals is not None:
            # translation along a direction no surface normal faces is unobservable (a plane, a corridor)
            ev = np.linalg.eigvalsh(normals.T @ normals / len(normals))
            if ev[0] < self.cfg.min_constraint * ev[-1]:
                return RegistrationResult(T, fitness, rmse, iterations, False, info,
                                          f"degenerate geometry: translation unconstrained (normal spread {ev[0]:.1e})")
        return RegistrationResult(T, fitness, rmse, iterations, converged, info)

    def _small_step(self, dT: F64) -> bool:
        c = self.cfg
        angle = np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1))
        return bool(np.linalg.norm(dT[:3, 3]) < c.translation_eps_m and angle < c.rotation_eps_rad)

    def _align(
        self, src: Level, tgt: Level, T: F64, max_d: float, corr: tuple[F64, F64] | None, level: int
    ) -> tuple[F64, int, bool, str]:
        """Iterate from ``T``; returns (T, iterations, converged, failure reason or '')."""
        raise NotImplementedError

    # -- the iteration shared by the nearest-neighbour variants -------------------------------------------
    def _nn_loop(self, src_pts: F64, tgt: Level, T: F64, max_d: float, step: Any) -> tuple[F64, int, bool, str]:
        for it in range(1, self.cfg.max_iterations + 1):
            p = transform_points(T, src_pts)
            d, j = tgt.tree.query(p, distance_upper_bound=max_d, workers=self.cfg.threads)
            m = np.isfinite(d)
            if m.sum() < MIN_POINTS:
                return T, it, False, f"only {int(m.sum())} correspondences within {max_d:.3f} m"
            dT = step(p[m], tgt.points[j[m]], None if tgt.normals is None else tgt.normals[j[m]], d[m])
            T = dT @ T
            if self._small_step(dT):
                return T, it, True, ""
        return T, self.cfg.max_iterations, False, ""


def _point_to_plane_step(p: F64, q: F64, n: F64, w: F64 | None = None) -> F64:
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
    return se3_exp(x)


# -- the variants ----------------------------------------------------------------------------------------
class PointToPointKdTree(DenseIcp):
    """Point-to-point ICP with k-d tree nearest neighbours (scipy cKDTree), closed-form Umeyama steps."""

    name = "point_to_point_kdtree"

    def _align(self, src, tgt, T, max_d, corr, level):  # type: ignore[no-untyped-def, override]
        return self._nn_loop(src.points, tgt, T, max_d, lambda p, q, n, d: umeyama(p, q))


class PointToPlane(DenseIcp):
    """Point-to-plane ICP with target normals from the organized depth image."""

    name = "point_to_plane"

    def _align(self, src, tgt, T, max_d, corr, level):  # type: ignore[no-untyped-def, override]
        return self._nn_loop(src.points, tgt, T, max_d, lambda p, q, n, d: _point_to_plane_step(p, q, n))


class RandomConfig(IcpConfig):
    source_samples: int = Field(1000, ge=10, description="random source points per iteration")
    target_samples: int = Field(3000, ge=10, description="random target points searched by brute force")
    seed: int = 0


class PointToPointRandom(DenseIcp):
    """The thesis's standard ICP with random points: random subsets, brute-force nearest neighbours."""

    name = "point_to_point_random"
    Config = RandomConfig

    def _align(self, src, tgt, T, max_d, corr, level):  # type: ignore[no-untyped-def, override]
        c: RandomConfig = self.config  # type: ignore[assignment]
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


class PointToPointMatched(DenseIcp):
    """The thesis's standard ICP with matched points: ICP over the feature-matched 3D points only."""

    name = "point_to_point_matched"

    def register(self, source, target, T_init, correspondences=None):  # type: ignore[no-untyped-def, override]
        if correspondences is None or len(correspondences[0]) < 3:
            return RegistrationResult.failed("no feature correspondences to run matched-point ICP on", T_init)
        src_pts, tgt_pts = correspondences
        ok = np.isfinite(src_pts).all(1) & np.isfinite(tgt_pts).all(1)
        src_pts, tgt_pts = src_pts[ok], tgt_pts[ok]
        if len(src_pts) < 3:
            return RegistrationResult.failed("fewer than 3 matched points with depth", T_init)
        level = Level(0.0, tgt_pts, None)
        T = self._initial(T_init)
        step = lambda p, q, n, d: umeyama(p, q)  # noqa: E731
        T, it, converged, why = _sparse_loop(self, src_pts, level, T, self.cfg.max_correspondence_m, step)
        if why:
            return RegistrationResult.failed(why, T)
        return self._evaluate(source.finest, target.finest, T, it, converged)


def _sparse_loop(icp: DenseIcp, src: F64, tgt: Level, T: F64, max_d: float, step: Any) -> tuple[F64, int, bool, str]:
    for it in range(1, icp.cfg.max_iterations + 1):
        p = transform_points(T, src)
        d, j = tgt.tree.query(p, distance_upper_bound=max_d)
        m = np.isfinite(d)
        if m.sum() < 3:
            return T, it, False, f"only {int(m.sum())} matched points within {max_d:.3f} m"
        dT = step(p[m], tgt.points[j[m]], None, d[m])
        T = dT @ T
        if icp._small_step(dT):
            return T, it, True, ""
    return T, icp.cfg.max_iterations, False, ""


# -- IRLS robust ICP: the thesis's winner ----------------------------------------------------------------
KERNELS: dict[str, tuple[float, Any]] = {
    # name: (default tuning constant c for residuals in units of the robust scale, weight function of u=r/c)
    "huber": (1.345, lambda u: np.where(np.abs(u) <= 1.0, 1.0, 1.0 / np.maximum(np.abs(u), 1e-12))),
    "tukey": (4.685, lambda u: np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)),
    "cauchy": (2.3849, lambda u: 1.0 / (1.0 + u**2)),
    "geman_mcclure": (1.0, lambda u: 1.0 / (1.0 + u**2) ** 2),
    "welsch": (2.9846, lambda u: np.exp(-(u**2))),
}


class IrlsConfig(IcpConfig):
    kernel: Literal["huber", "tukey", "cauchy", "geman_mcclure", "welsch"] = "tukey"
    tuning: float | None = Field(None, gt=0, description="kernel constant in robust-scale units (default per kernel)")
    metric: Literal["point_to_point", "point_to_plane"] = "point_to_plane"
    min_scale_m: float = Field(0.002, gt=0, description="floor of the MAD scale (sensor noise level)")


def robust_weights(residuals: F64, kernel: str, tuning: float | None, min_scale: float) -> F64:
    """M-estimator weights of residuals, scaled by the MAD (1.4826 * median |r|)."""
    c0, fn = KERNELS[kernel]
    scale = max(1.4826 * float(np.median(np.abs(residuals))), min_scale)
    return fn(residuals / ((tuning or c0) * scale))


class Irls(DenseIcp):
    """IRLS robust ICP: M-estimator weights (Huber, Tukey, Cauchy, Geman-McClure, Welsch) with MAD scale."""

    name = "irls"
    Config = IrlsConfig

    def _align(self, src, tgt, T, max_d, corr, level):  # type: ignore[no-untyped-def, override]
        c: IrlsConfig = self.config  # type: ignore[assignment]

        def step(p: F64, q: F64, n: F64 | None, d: F64) -> F64:
            if c.metric == "point_to_plane" and n is not None:
                r = np.einsum("ij,ij->i", p - q, n)
                w = robust_weights(r, c.kernel, c.tuning, c.min_scale_m)
                return _point_to_plane_step(p, q, n, w) if w.sum() > 0 else np.eye(4)
            w = robust_weights(d, c.kernel, c.tuning, c.min_scale_m)
            return umeyama(p, q, weights=w) if np.count_nonzero(w) >= 3 else np.eye(4)

        return self._nn_loop(src.points, tgt, T, max_d, step)


# -- adapters over compiled cores ------------------------------------------------------------------------
class GicpConfig(IcpConfig):
    method: Literal["GICP", "VGICP", "ICP", "PLANE_ICP"] = "GICP"
    num_neighbors: int = Field(10, ge=5, description="neighbours for covariance estimation")
    vgicp_voxel_m: float = Field(0.05, gt=0, description="voxel size of the VGICP map")


class SmallGicp(DenseIcp):
    """small-gicp adapter (GICP, VGICP, ICP, PLANE_ICP) with indoor-scale defaults."""

    name = "gicp"
    Config = GicpConfig

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        """Everything in small-gicp's C++: voxel downsampling, k-d tree, normals and covariances (the normals
        also serve the degeneracy check)."""
        import small_gicp

        c: GicpConfig = self.config  # type: ignore[assignment]
        pts, _ = frame_points(frame, self._stride(frame), c.min_depth_m, c.max_depth_m)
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

        c: GicpConfig = self.config  # type: ignore[assignment]
        tree = small_gicp.KdTree(cloud, c.threads)
        small_gicp.estimate_normals_covariances(cloud, tree, c.num_neighbors, c.threads)
        return {"cloud": cloud, "tree": tree}

    def _level(self, prepared: PreparedFrame, k: int) -> dict[str, Any]:
        """Level ``k``'s small-gicp structures, rebuilt if :meth:`release` gave them back: from the same points in
        the same order, so the same tree, covariances and results. A whole new entry is put in place, so a thread
        that holds the old one is not disturbed."""
        native: dict[str, Any] = prepared.extra.get(f"level{k}") or {}
        if "cloud" not in native:
            import small_gicp

            native = self._native(small_gicp.PointCloud(prepared.levels[k].points))
            prepared.levels[k].native_tree = native["tree"]
            prepared.extra[f"level{k}"] = native
        return native

    def release(self, prepared: Any) -> None:
        """Keep the points and normals (about 50 bytes a point); the cloud with its covariances, its k-d tree and the
        VGICP voxel map (about 400 bytes a point) are rebuilt when the keyframe is used again."""
        if not isinstance(prepared, PreparedFrame):
            return
        for k, level in enumerate(prepared.levels):
            prepared.extra[f"level{k}"] = {}
            level.native_tree = None  # a thread evaluating meanwhile searches a SciPy tree: the same neighbours

    def evaluate(self, source: PreparedFrame, target: PreparedFrame, T_target_source: F64) -> RegistrationResult:
        self._level(target, len(target.levels) - 1)  # the evaluation searches the target's finest tree
        return super().evaluate(source, target, T_target_source)

    def register(self, source, target, T_init, correspondences=None):  # type: ignore[no-untyped-def, override]
        import small_gicp

        c: GicpConfig = self.config  # type: ignore[assignment]
        T = self._initial(T_init)
        if (too_few := self._too_few_points(source, target, T)) is not None:
            return too_few
        iterations, converged = 0, False
        for k, level in enumerate(source.levels):
            s, t = self._level(source, k), self._level(target, k)
            kwargs = dict(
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
            vmap = small_gicp.GaussianVoxelMap(max(self.config.vgicp_voxel_m, voxel))  # type: ignore[attr-defined]
            vmap.insert(level["cloud"])
            level["voxelmap"] = vmap
        return level["voxelmap"]


class KissConfig(IcpConfig):
    max_points_per_voxel: int = Field(20, ge=1)
    map_voxel_m: float = Field(0.05, gt=0, description="voxel size of KISS-ICP's hash map")
    kernel_m: float = Field(0.01, gt=0, description="Geman-McClure kernel scale of KISS-ICP (metres)")
    convergence: float = Field(1e-4, gt=0, description="KISS-ICP convergence criterion")


class KissIcp(DenseIcp):
    """KISS-ICP adapter: its voxel hash map and robust point-to-point registration, indoor defaults."""

    name = "kiss_icp"
    Config = KissConfig

    def __init__(self, config: PluginConfig | None = None) -> None:
        super().__init__(config)
        from kiss_icp.registration import Registration as KissRegistration

        c: KissConfig = self.config  # type: ignore[assignment]
        self._reg = KissRegistration(c.max_iterations, c.convergence, c.threads)

    def prepare(self, frame: RGBDFrame) -> PreparedFrame:
        from kiss_icp.mapping import VoxelHashMap

        c: KissConfig = self.config  # type: ignore[assignment]
        prepared = super().prepare(frame)
        vmap = VoxelHashMap(c.map_voxel_m, c.max_depth_m * 2, c.max_points_per_voxel)
        vmap.add_points(prepared.finest.points)
        prepared.extra["map"] = vmap
        return prepared

    def register(self, source, target, T_init, correspondences=None):  # type: ignore[no-untyped-def, override]
        c: KissConfig = self.config  # type: ignore[assignment]
        T = self._initial(T_init)
        if (too_few := self._too_few_points(source, target, T)) is not None:
            return too_few
        T = np.asarray(
            self._reg.align_points_to_map(source.finest.points, target.extra["map"], T, c.max_correspondence_m, c.kernel_m)
        )
        # KISS-ICP does not report iterations or convergence; its own criterion decides when it stops
        return self._evaluate(source.finest, target.finest, T, 0, True)


class RgbdOdometryConfig(IcpConfig):
    kind: Literal["rgb_depth", "rgb", "depth"] = Field(
        "rgb_depth", description="photometric + geometric (rgb_depth), photometric only (rgb), geometric only (depth)"
    )
    iterations: list[int] = Field([7, 7, 7, 10], description="iterations per pyramid level, coarse last")


class RgbdOdometry(DenseIcp):
    """Photometric (+ geometric) RGB-D odometry: OpenCV's dense intensity and depth alignment (Steinbruecker
    et al. 2011, with the ICP term of KinectFusion), scored on the same dense clouds as the ICP variants.

    OpenCV's solver does not take an initial guess; it searches a coarse-to-fine pyramid from identity.
    """

    name = "rgbd_odometry"
    Config = RgbdOdometryConfig
    _KINDS = {"rgb_depth": "OdometryType_RGB_DEPTH", "rgb": "OdometryType_RGB", "depth": "OdometryType_DEPTH"}

    def __init__(self, config: PluginConfig | None = None) -> None:
        super().__init__(config)
        self._odometry: dict[Any, Any] = {}

    def _solver(self, camera: Any) -> Any:
        import cv2

        c: RgbdOdometryConfig = self.config  # type: ignore[assignment]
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

    def register(self, source, target, T_init, correspondences=None):  # type: ignore[no-untyped-def, override]
        if (too_few := self._too_few_points(source, target, T_init)) is not None:
            return too_few
        ok, Rt = self._solver(target.extra["camera"]).compute(target.extra["odometry_frame"], source.extra["odometry_frame"])
        if not ok:
            return RegistrationResult.failed("OpenCV RGB-D odometry did not converge", T_init)
        T = np.linalg.inv(np.asarray(Rt, dtype=np.float64))  # compute(target, source) gives T_source_target
        return self._evaluate(source.finest, target.finest, T, int(sum(self.config.iterations)), True)  # type: ignore[attr-defined]


VARIANTS = (PointToPointRandom, PointToPointMatched, PointToPointKdTree, Irls, PointToPlane, SmallGicp, KissIcp, RgbdOdometry)


@hookimpl
def slamkit_register_registrations(registry: Any) -> None:
    for cls in VARIANTS:
        registry.add(cls)
