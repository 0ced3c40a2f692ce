from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from slamkit.core.geometry import quat_xyzw_from_rotation, se3, se3_inverse, transform_points, umeyama, voxel_downsample
from slamkit.core.projection import backproject_depth, lift_pixels, organized_normals
from slamkit.core.types import CameraModel

CAM = CameraModel(64, 48, 50.0, 52.0, 31.5, 23.5, (), 5000.0)
vec3 = st.lists(st.floats(-5, 5), min_size=3, max_size=3)
rotvec = st.lists(st.floats(-3, 3), min_size=3, max_size=3)


def _T(rv, t):
    return se3(Rotation.from_rotvec(rv).as_matrix(), np.array(t))


@settings(max_examples=50, deadline=None)
@given(rotvec, vec3, rotvec, vec3)
def test_se3_inverse_and_composition(rv1, t1, rv2, t2):
    A, B = _T(rv1, t1), _T(rv2, t2)
    np.testing.assert_allclose(se3_inverse(A) @ A, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(se3_inverse(A @ B), se3_inverse(B) @ se3_inverse(A), atol=1e-9)
    p = np.array([[0.3, -1.0, 2.0]])
    np.testing.assert_allclose(transform_points(A @ B, p), transform_points(A, transform_points(B, p)), atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(rotvec)
def test_quaternion_round_trip_is_xyzw_with_positive_w(rv):
    R = Rotation.from_rotvec(rv).as_matrix()
    q = quat_xyzw_from_rotation(R)
    assert q[3] >= 0
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-9)  # scipy reads x, y, z, w


@settings(max_examples=40, deadline=None)
@given(rotvec, vec3, st.integers(0, 2**31 - 1))
def test_umeyama_recovers_rigid_transform(rv, t, seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-1, 1, (50, 3))
    T = _T(rv, t)
    dst = transform_points(T, src)
    np.testing.assert_allclose(umeyama(src, dst), T, atol=1e-8)


def test_umeyama_with_scale_and_weights():
    rng = np.random.default_rng(1)
    src = rng.uniform(-1, 1, (40, 3))
    T = _T([0.1, 0.2, -0.3], [1, 2, 3])
    dst = 2.5 * src @ T[:3, :3].T + T[:3, 3]
    S = umeyama(src, dst, with_scale=True)
    assert np.linalg.det(S[:3, :3]) ** (1 / 3) == pytest.approx(2.5, rel=1e-9)
    # zero weight on corrupted rows leaves the fit exact
    bad = transform_points(T, src)
    bad[:10] += 5.0
    w = np.ones(40)
    w[:10] = 0
    np.testing.assert_allclose(umeyama(src, bad, weights=w), T, atol=1e-9)


def test_umeyama_rejects_degenerate_input():
    with pytest.raises(ValueError):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


def test_backprojection_inverts_projection():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (CAM.height, CAM.width)).astype(np.float32)
    depth[5, 7] = 0.0
    pts, idx = backproject_depth(depth, CAM)
    assert len(pts) == CAM.width * CAM.height - 1
    u = pts[:, 0] / pts[:, 2] * CAM.fx + CAM.cx
    v = pts[:, 1] / pts[:, 2] * CAM.fy + CAM.cy
    np.testing.assert_allclose(u, idx % CAM.width, atol=1e-3)
    np.testing.assert_allclose(v, idx // CAM.width, atol=1e-3)
    # strided indices still point into the full image
    pts2, idx2 = backproject_depth(depth, CAM, stride=3)
    np.testing.assert_allclose(pts2[:, 2], depth.ravel()[idx2])


def test_lift_pixels_handles_distortion_and_missing_depth():
    cam = CameraModel(640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633), 5000.0)
    depth = np.full((480, 640), 2.0, np.float32)
    depth[10, 10] = 0
    # project known points through the distortion model, then lift them back
    import cv2

    P = np.array([[0.5, 0.3, 2.0], [-0.6, -0.4, 2.0], [0.0, 0.0, 2.0]])
    uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion))
    lifted = lift_pixels(uv.reshape(-1, 2).astype(np.float32), depth, cam)
    np.testing.assert_allclose(lifted, P, atol=2e-3)
    assert np.isnan(lift_pixels(np.array([[10.0, 10.0]], np.float32), depth, cam)).all()


def test_voxel_downsample_takes_centroids():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [1.01, 0, 0]])
    out, _ = voxel_downsample(pts, 0.1)
    assert len(out) == 2
    assert np.allclose(sorted(out[:, 0]), [0.02, 1.01])


def test_organized_normals_of_a_tilted_plane_face_the_camera():
    h, w = 80, 100
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    x, y = (u - w / 2) / 50, (v - h / 2) / 50
    z = 2.0 / (1 + 0.5 * x)  # plane z + 0.5 x z = 2  -> normal ~ (0.5, 0, 1)
    img = np.stack([x * z, y * z, z], axis=2).astype(np.float32)
    n = organized_normals(img).reshape(-1, 3)
    ok = np.isfinite(n).all(axis=1)
    assert ok.mean() > 0.8  # only the border (window not full) is left out
    expected = -np.array([0.5, 0, 1]) / np.linalg.norm([0.5, 0, 1])
    np.testing.assert_allclose(n[ok], np.broadcast_to(expected, n[ok].shape), atol=1e-3)
    img[10:14, 10:14] = np.nan  # holes stay holes and do not bleed into their neighbours' normals
    n2 = organized_normals(img)
    assert np.isnan(n2[10:14, 10:14]).all()
    ok2 = np.isfinite(n2).all(axis=2)
    np.testing.assert_allclose(n2[ok2], np.broadcast_to(expected, n2[ok2].shape), atol=1e-3)
