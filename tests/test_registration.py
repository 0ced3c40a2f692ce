"""Known-answer tests of every ICP variant, the estimators, features and matchers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from slamkit_plugins.registration.dense import Level, PreparedFrame

from slamkit.core.geometry import rotation_angle_deg, se3, se3_inverse, transform_points
from slamkit.core.types import CameraModel, Features, Matches, RGBDFrame
from slamkit.testing import make_catalog, resolve

ICP_VARIANTS = ["point_to_point_random", "point_to_point_matched", "point_to_point_kdtree", "irls",
                "point_to_plane", "gicp", "kiss_icp"]


def _errors(T_est, T_true):
    D = se3_inverse(T_true) @ T_est
    return float(np.linalg.norm(D[:3, 3])), rotation_angle_deg(D[:3, :3])


def _build(kind_section, name, **cfg):
    overrides = ["source.type=synthetic", f"{kind_section}.type={name}"]
    overrides += [f"{kind_section}.{k}={v}" for k, v in cfg.items()]
    return resolve(overrides).stage(kind_section).build()


@pytest.fixture(scope="module")
def frame_pair():
    """Two synthetic 320x240 frames 6 frames apart (a few cm, a few degrees) and their true T_0_6."""
    src = resolve(["source.type=synthetic", "source.width=320", "source.height=240", "source.n_frames=12"]).stage("source").build()
    f0, f1 = src.render(0), src.render(6)
    gt = src.ground_truth()
    T_true = se3_inverse(gt[0].T_world_cam) @ gt[6].T_world_cam
    return f0, f1, T_true


@pytest.fixture(scope="module")
def feature_guess(frame_pair):
    f0, f1, _ = frame_pair
    sift = _build("features", "sift")
    matcher = _build("matcher", "bf_ratio")
    est = _build("estimator", "ransac_3d")
    a, b = sift.extract(f1), sift.extract(f0)
    m = matcher.match(a, b)
    e = est.estimate(a, b, m, f1)
    assert e.success
    inl = m.subset(e.inliers)
    corr = (a.points_cam[inl.query_idx].astype(float), b.points_cam[inl.train_idx].astype(float))
    return e, corr


def test_motion_between_the_test_frames_is_not_trivial(frame_pair):
    t, r = _errors(np.eye(4), frame_pair[2])
    assert t > 0.02 or r > 1.0


@pytest.mark.parametrize("name", ICP_VARIANTS)
def test_icp_variant_recovers_known_motion_from_feature_guess(name, frame_pair, feature_guess):
    f0, f1, T_true = frame_pair
    estimate, corr = feature_guess
    # every variant on the same points: every second pixel of the 320-pixel frames (pixel_stride is given at 640)
    icp = _build("registration", name, pixel_stride=4)
    res = icp.register(icp.prepare(f1), icp.prepare(f0), estimate.T_target_source, corr)
    assert res.success, res.reason
    t_err, r_err = _errors(res.T_target_source, T_true)
    # point-to-point variants slide a little on noisy voxelized surfaces; the plane-aware ones do not
    tol_t, tol_r = {"point_to_point_matched": (0.02, 1.0), "point_to_point_random": (0.012, 0.6),
                    "point_to_point_kdtree": (0.012, 0.6), "kiss_icp": (0.012, 0.6)}.get(name, (0.006, 0.4))
    assert t_err < tol_t and r_err < tol_r, (t_err, r_err)
    assert 0.5 < res.fitness <= 1.0 and res.rmse < 0.02 and res.information.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(res.information) > 0)


@pytest.mark.parametrize("name", ["point_to_plane", "irls", "gicp", "rgbd_odometry"])
def test_icp_variant_without_a_guess_from_small_offset(name, frame_pair):
    """Every variant can run without a feature guess (identity start) over a small motion."""
    src = resolve(["source.type=synthetic", "source.width=320", "source.height=240"]).stage("source").build()
    f0, f1 = src.render(0), src.render(2)
    gt = src.ground_truth()
    T_true = se3_inverse(gt[0].T_world_cam) @ gt[2].T_world_cam
    icp = _build("registration", name, use_initial_guess="false")
    res = icp.register(icp.prepare(f1), icp.prepare(f0), T_true)  # guess ignored by config
    t_err, r_err = _errors(res.T_target_source, T_true)
    assert res.success and t_err < 0.006 and r_err < 0.4, (res.reason, t_err, r_err)


# -- robust ICP with gross outliers -----------------------------------------------------------------------
def _box_room(rng, n=6000):
    """Points on the floor, two walls and a box: every direction constrained; analytic normals."""
    pts, nrm = [], []
    k = n // 4
    u, v = rng.uniform(0, 2, (2, k))
    pts += [np.stack([u, v, np.zeros(k)], 1), np.stack([u, np.zeros(k), v * 0.8], 1),
            np.stack([np.zeros(k), u, v * 0.8], 1)]
    nrm += [np.tile([0, 0, 1.0], (k, 1)), np.tile([0, 1.0, 0], (k, 1)), np.tile([1.0, 0, 0], (k, 1))]
    a, b = rng.uniform(0.6, 1.0, (2, k))
    pts.append(np.stack([a, b, np.full(k, 0.5)], 1))
    nrm.append(np.tile([0, 0, 1.0], (k, 1)))
    return np.concatenate(pts) + np.array([-1, -1, 2.0]), np.concatenate(nrm)


def _prepared(points, normals):
    return PreparedFrame([Level(0.0, points, normals)])


def _outlier_case(seed=3, fraction=0.3):
    rng = np.random.default_rng(seed)
    tgt, n_t = _box_room(rng)
    T_true = se3(Rotation.from_rotvec([0.02, -0.03, 0.015]).as_matrix(), [0.03, -0.02, 0.025])
    src_in = transform_points(se3_inverse(T_true), tgt) + rng.normal(0, 0.002, tgt.shape)
    n_s = n_t @ se3_inverse(T_true)[:3, :3].T
    n_out = int(fraction / (1 - fraction) * len(src_in))
    # gross outliers: a ghost of part of the scene, 10-20 cm off (something that moved between the frames)
    base = src_in[rng.integers(0, len(src_in), n_out)]
    off = np.array([0.12, 0.08, 0.1]) + rng.normal(0, 0.02, (n_out, 3))
    src = np.concatenate([src_in, base + off])
    src_n = np.concatenate([n_s, np.tile([0, 0, 1.0], (n_out, 1))])
    return _prepared(src, src_n), _prepared(tgt, n_t), T_true


def test_irls_survives_30_percent_outliers_where_least_squares_fails():
    src, tgt, T_true = _outlier_case()
    common = {"max_correspondence_m": 0.5, "max_iterations": 60}
    plain = _build("registration", "point_to_point_kdtree", **common)
    robust = _build("registration", "irls", metric="point_to_point", kernel="tukey", **common)
    r_plain = plain.register(src, tgt, np.eye(4))
    r_robust = robust.register(src, tgt, np.eye(4))
    t_plain, a_plain = _errors(r_plain.T_target_source, T_true)
    t_rob, a_rob = _errors(r_robust.T_target_source, T_true)
    assert t_plain > 0.01 or a_plain > 0.5, "plain least squares should be dragged by the outliers"
    assert t_rob < 0.003 and a_rob < 0.1, (t_rob, a_rob)


@pytest.mark.parametrize("kernel", ["huber", "tukey", "cauchy", "geman_mcclure", "welsch"])
def test_every_irls_kernel_beats_least_squares(kernel):
    src, tgt, T_true = _outlier_case(seed=4)
    common = {"max_correspondence_m": 0.5, "max_iterations": 80}
    t_plain, _ = _errors(_build("registration", "point_to_point_kdtree", **common).register(src, tgt, np.eye(4)).T_target_source, T_true)
    res = _build("registration", "irls", kernel=kernel, **common).register(src, tgt, np.eye(4))
    t_rob, _ = _errors(res.T_target_source, T_true)
    assert t_rob < 0.5 * t_plain, (kernel, t_rob, t_plain)
    if kernel != "huber":  # Huber is not redescending: it damps outliers but never ignores them
        assert t_rob < 0.01, (kernel, t_rob)


@pytest.mark.parametrize("planes", [False, True])
def test_information_is_in_gtsam_coordinates(planes):
    """The information matrix is the Gauss-Newton Hessian for T_target_source perturbed on the right (in the
    source frame), the tangent space GTSAM's BetweenFactorPose3 whitens in; checked against a numerical
    Jacobian of the residuals (point-to-plane where the target has normals, point-to-point where it has none)
    at a large rotation and offset, where the target frame's Hessian differs."""
    import gtsam

    rng = np.random.default_rng(5)
    tgt, n_t = _box_room(rng, 2000)
    T = se3(Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix(), [0.4, -0.3, 0.5])
    src = transform_points(se3_inverse(T), tgt)
    res = _build("registration", "point_to_plane", max_correspondence_m=0.01).evaluate(
        _prepared(src, n_t @ T[:3, :3] if planes else None), _prepared(tgt, n_t if planes else None), T)

    def residuals(xi):
        moved = transform_points(T @ gtsam.Pose3.Expmap(xi).matrix(), src) - tgt
        return np.einsum("ij,ij->i", moved, n_t) if planes else moved.ravel()

    J = np.stack([(residuals(h) - residuals(-h)) / 2e-6 for h in np.eye(6) * 1e-6], axis=1)
    H = J.T @ J
    assert np.allclose(res.information / np.abs(res.information).max(), H / np.abs(H).max(), atol=1e-6)


# -- bad input ---------------------------------------------------------------------------------------------
def _frame(depth, color=None, index=0):
    cam = CameraModel(depth.shape[1], depth.shape[0], 262.5, 262.5, depth.shape[1] / 2, depth.shape[0] / 2)
    color = np.zeros((*depth.shape, 3), np.uint8) if color is None else color
    return RGBDFrame(index, float(index), color, depth.astype(np.float32), cam)


@pytest.mark.parametrize("name", ICP_VARIANTS)
def test_empty_and_nan_clouds_fail_with_a_reason(name):
    icp = _build("registration", name)
    empty = icp.prepare(_frame(np.zeros((60, 80))))
    nan = icp.prepare(_frame(np.full((60, 80), np.nan)))
    for a, b in ((empty, empty), (nan, empty)):
        res = icp.register(a, b, np.eye(4), None)
        assert not res.success and res.reason


def test_single_plane_is_reported_degenerate():
    depth = np.full((120, 160), 1.5)  # a wall straight ahead: sliding along it is unobservable
    icp = _build("registration", "point_to_point_kdtree")
    p = icp.prepare(_frame(depth))
    res = icp.register(p, p, np.eye(4))
    assert not res.success and "degenerate" in res.reason


def test_identical_frames_give_identity(frame_pair):
    f0 = frame_pair[0]
    icp = _build("registration", "point_to_plane")
    p = icp.prepare(f0)
    res = icp.register(p, p, np.eye(4))
    assert res.success
    np.testing.assert_allclose(res.T_target_source, np.eye(4), atol=1e-6)
    assert res.fitness > 0.99 and res.rmse < 1e-6


# -- estimators --------------------------------------------------------------------------------------------
CAM = CameraModel(640, 480, 525.0, 525.0, 319.5, 239.5)


def _project(P):
    uv = P[:, :2] / P[:, 2:3] * [CAM.fx, CAM.fy] + [CAM.cx, CAM.cy]
    return uv.astype(np.float32)


def _feature_case(rng, n=300, outlier_fraction=0.3, planar=False):
    T_true = se3(Rotation.from_rotvec([0.03, -0.05, 0.02]).as_matrix(), [0.06, -0.03, 0.04])  # T_train_query
    if planar:
        xy = rng.uniform(-1, 1, (n, 2))
        P_train = np.concatenate([xy, np.full((n, 1), 2.5)], 1)
    else:
        P_train = np.stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-0.9, 0.9, n), rng.uniform(1.0, 3.5, n)], 1)
    P_query = transform_points(se3_inverse(T_true), P_train)
    uv_q, uv_t = _project(P_query), _project(P_train)
    noisy_q = P_query + rng.normal(0, 0.002, P_query.shape)
    desc = np.zeros((n, 128), np.float32)
    q = Features(uv_q + rng.normal(0, 0.3, uv_q.shape).astype(np.float32), desc, noisy_q.astype(np.float32))
    t = Features(uv_t, desc, P_train.astype(np.float32))
    train_idx = np.arange(n)
    bad = rng.random(n) < outlier_fraction
    train_idx[bad] = rng.permutation(np.flatnonzero(bad))  # shuffled partners: gross outliers
    truly_bad = train_idx != np.arange(n)
    m = Matches(np.arange(n), train_idx, np.zeros(n, np.float32))
    frame = _frame(np.ones((480, 640)))
    frame = RGBDFrame(0, 0.0, frame.color, frame.depth_m, CAM)
    return q, t, m, frame, T_true, truly_bad


@pytest.mark.parametrize(("name", "planar"), [("ransac_3d", False), ("pnp_ransac", False), ("homography_ransac", True)])
def test_estimators_recover_motion_and_reject_outliers(name, planar):
    rng = np.random.default_rng(7)
    q, t, m, frame, T_true, truly_bad = _feature_case(rng, planar=planar)
    est = _build("estimator", name).estimate(q, t, m, frame)
    assert est.success, est.reason
    t_err, r_err = _errors(est.T_target_source, T_true)
    assert t_err < 0.01 and r_err < 0.3, (t_err, r_err)
    assert not np.any(est.inliers & truly_bad), "an outlier survived"
    assert est.inliers.sum() > 0.8 * (~truly_bad).sum()
    assert 0.5 < est.confidence <= 1.0


@pytest.mark.parametrize("name", ["ransac_3d", "pnp_ransac", "homography_ransac"])
def test_estimators_report_too_few_inliers_as_failure(name):
    rng = np.random.default_rng(1)
    q, t, m, frame, _, _ = _feature_case(rng, n=8, outlier_fraction=0.0)
    est = _build("estimator", name).estimate(q, t, m, frame)
    assert not est.success and est.reason and est.n_inliers == 0
    # pure noise: matches that agree on nothing
    q, t, m, frame, _, _ = _feature_case(rng, n=200, outlier_fraction=1.0)
    est = _build("estimator", name).estimate(q, t, m, frame)
    assert not est.success and est.reason


# -- features and matchers ---------------------------------------------------------------------------------
def test_feature_plugins_available_in_this_build():
    names = set(make_catalog().registry("features").names())
    assert {"sift", "orb"} <= names
    import cv2

    assert ("brisk" in names) == hasattr(cv2, "BRISK_create")


@pytest.mark.parametrize("name", ["sift", "orb"])
def test_features_lift_to_depth(name, frame_pair):
    f0 = frame_pair[0]
    feats = _build("features", name, max_features=500).extract(f0)
    assert 100 < len(feats) <= 500
    z = feats.points_cam[:, 2]
    ok = np.isfinite(z)
    assert ok.mean() > 0.95  # masked to valid depth
    cols = np.rint(feats.keypoints_px[ok, 0]).astype(int)
    rows = np.rint(feats.keypoints_px[ok, 1]).astype(int)
    np.testing.assert_allclose(z[ok], f0.depth_m[rows, cols])
    assert feats.binary == (name == "orb")


def test_root_sift_descriptors_are_unit_length(frame_pair):
    feats = _build("features", "sift", root_sift="true").extract(frame_pair[0])
    np.testing.assert_allclose(np.linalg.norm(feats.descriptors, axis=1), 1.0, atol=1e-5)


def test_sift_descriptors_are_kept_as_bytes_without_loss(frame_pair):
    import cv2

    sift = _build("features", "sift", image_scale="1.0", mask_invalid_depth="false")
    feats = sift.extract(frame_pair[0])
    assert feats.descriptors.dtype == np.uint8 and not feats.binary
    # OpenCV's own float32 descriptors of the same keypoints hold exactly those values
    kps = [cv2.KeyPoint(float(x), float(y), float(s)) for (x, y), s in zip(feats.keypoints_px, feats.sizes)]
    _, ref = cv2.SIFT_create().compute(frame_pair[0].gray, kps)
    assert ref.dtype == np.float32 and np.all(ref == np.round(ref)) and ref.max() <= 255
    assert len(ref) == len(feats.descriptors)


def test_textureless_frame_gives_no_features_and_no_crash():
    flat = _frame(np.ones((120, 160)), np.full((120, 160, 3), 128, np.uint8))
    for name in ("sift", "orb"):
        feats = _build("features", name).extract(flat)
        assert len(feats) == 0
        matches = _build("matcher", "bf_ratio").match(feats, feats)
        assert len(matches) == 0
        est = _build("estimator", "ransac_3d").estimate(feats, feats, matches, flat)
        assert not est.success


@pytest.mark.parametrize("matcher", ["bf_ratio", "flann"])
@pytest.mark.parametrize("feature", ["sift", "orb"])
def test_matchers_find_geometrically_consistent_matches(matcher, feature, frame_pair):
    f0, f1, T_true = frame_pair
    ext = _build("features", feature)
    a, b = ext.extract(f1), ext.extract(f0)
    m = _build("matcher", matcher).match(a, b)
    assert len(m) > 50
    assert len(np.unique(m.train_idx)) == len(m)  # one query per train keypoint
    pa, pb = a.points_cam[m.query_idx], b.points_cam[m.train_idx]
    ok = np.isfinite(pa).all(1) & np.isfinite(pb).all(1)
    err = np.linalg.norm(transform_points(T_true, pa[ok]) - pb[ok], axis=1)
    assert np.mean(err < 0.05) > 0.6  # most matches are right before any RANSAC
    mutual = _build("matcher", matcher, mutual="true").match(a, b)
    strict = _build("matcher", matcher, ratio=0.6).match(a, b)
    assert len(mutual) <= len(m) and len(strict) < len(m)


@pytest.mark.parametrize("method", ["VGICP", "ICP", "PLANE_ICP"])
def test_every_small_gicp_method_recovers_the_motion(method, frame_pair, feature_guess):
    f0, f1, T_true = frame_pair
    estimate, corr = feature_guess
    icp = _build("registration", "gicp", method=method)
    res = icp.register(icp.prepare(f1), icp.prepare(f0), estimate.T_target_source, corr)
    t_err, r_err = _errors(res.T_target_source, T_true)
    assert res.success and t_err < 0.012 and r_err < 0.6, (method, res.reason, t_err, r_err)


def test_pixel_stride_samples_the_scene_alike_at_any_resolution():
    """pixel_stride is given at 640 pixels wide: a 320-pixel frame of the same view gives as many points."""
    counts = {}
    for w, h in ((640, 480), (320, 240)):
        frame = resolve(["source.type=synthetic", f"source.width={w}", f"source.height={h}"]).stage("source").build().render(0)
        icp = _build("registration", "point_to_plane", voxel_m=0, pixel_stride=4)
        counts[w] = len(icp.prepare(frame).finest.points)
    assert counts[640] > 5000 and abs(counts[320] / counts[640] - 1) < 0.1, counts  # unscaled: a quarter


def test_gicp_release_keeps_results_identical(frame_pair):
    """A released keyframe gives back its small-gicp cloud, tree and voxel map, and the next registration
    against it rebuilds them from the same points: the same covariances to the last bit, and the same result
    (to 1e-12: two small-gicp threads sum in a varying order, so even a repeated call differs by 1e-16)."""
    f0, f1, T_true = frame_pair
    icp = _build("registration", "gicp", method="VGICP")
    src, tgt = icp.prepare(f1), icp.prepare(f0)
    covs = np.asarray(tgt.extra["level0"]["cloud"].covs())
    before = icp.register(src, tgt, T_true)
    icp.release(tgt)
    assert tgt.extra["level0"] == {} and tgt.levels[0].native_tree is None
    after = icp.register(src, tgt, T_true)
    assert np.array_equal(np.asarray(tgt.extra["level0"]["cloud"].covs()), covs)
    np.testing.assert_allclose(after.T_target_source, before.T_target_source, rtol=0, atol=1e-12)
    assert after.fitness == before.fitness and abs(after.rmse - before.rmse) < 1e-12
    np.testing.assert_allclose(after.information, before.information, rtol=1e-9)
    icp.release(tgt)
    assert abs(icp.evaluate(src, tgt, before.T_target_source).rmse - before.rmse) < 1e-12
