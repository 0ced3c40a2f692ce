from __future__ import annotations

import numpy as np

from slamkit.core.geometry import transform_points
from slamkit.core.projection import backproject_depth
from slamkit.testing import resolve


def _source(*overrides):
    return resolve(["source.type=synthetic", "source.width=320", "source.height=240", *overrides]).stage("source").build()


def test_same_seed_renders_identical_frames_and_other_seed_differs():
    a, b = _source().render(3), _source().render(3)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth_m, b.depth_m)
    c = _source("source.seed=5").render(3)
    assert not np.array_equal(a.color, c.color)


def test_depth_is_metric_consistent_with_ground_truth():
    """Back-projected clean depth of two frames lands on the same world surface (exact geometry)."""
    src = _source("source.noise=false")
    f0, f5 = src.render(0), src.render(5)
    gt = src.ground_truth()
    p0, _ = backproject_depth(f0.depth_m, f0.camera)
    w0 = transform_points(gt[0].T_world_cam, p0)
    # project world points of frame 0 into frame 5 and compare with frame 5's depth
    T_5w = np.linalg.inv(gt[5].T_world_cam)
    c5 = transform_points(T_5w, w0)
    cam = f5.camera
    u = np.rint(c5[:, 0] / c5[:, 2] * cam.fx + cam.cx).astype(int)
    v = np.rint(c5[:, 1] / c5[:, 2] * cam.fy + cam.cy).astype(int)
    inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height) & (c5[:, 2] > 0)
    d5 = f5.depth_m[v[inside], u[inside]]
    ok = d5 > 0
    err = np.abs(d5[ok] - c5[inside][ok, 2])
    assert inside.mean() > 0.5
    assert np.median(err) < 0.01  # pixel rounding only


def test_noise_follows_the_kinect_model_and_edges_are_missing():
    from slamkit.core.sensor import kinect_sigma_z

    clean, noisy = _source("source.noise=false").render(2), _source().render(2)
    both = (clean.depth_m > 0) & (noisy.depth_m > 0)
    z = clean.depth_m[both]
    err = noisy.depth_m[both] - z
    normalized = err / kinect_sigma_z(z)
    assert 0.85 < np.std(normalized) < 1.25  # sigma_z(z) = 0.0012 + 0.0019 (z - 0.4)^2, plus 1 mm steps
    near, far = z < np.median(z), z >= np.median(z)
    assert np.std(err[far]) > np.std(err[near])  # noise grows with depth
    assert 0.8 < (noisy.depth_m > 0).mean() < 0.999  # some readings missing (edges, grazing, dropouts)


def test_renders_texture_rich_enough_for_sift():
    import cv2

    f = _source("source.width=640", "source.height=480").render(0)
    assert len(cv2.SIFT_create().detect(f.gray)) > 300


def test_the_desk_path_moves_like_a_hand_held_camera_around_a_desk() -> None:
    """As fast as TUM's fr1/desk (about 0.4 m/s and 23 deg/s on average, peaks a few times that), close to a
    cluttered desk, and back where it started."""
    from scipy.spatial.transform import Rotation

    import slamkit

    rec = slamkit.open_recording(overrides=["source.type=synthetic", "source.path=desk", "source.n_frames=424",
                                            "source.width=160", "source.height=120"])
    source = slamkit.Session.open(rec).source()
    P = source.poses
    v = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1) * 30
    w = np.degrees(Rotation.from_matrix(np.einsum("nji,njk->nik", P[:-1, :3, :3], P[1:, :3, :3])).magnitude()) * 30
    assert 0.3 < v.mean() < 0.6 and v.max() > 1.8 * v.mean()
    assert 18 < w.mean() < 40 and w.max() > 2 * w.mean()
    assert np.linalg.norm(P[0, :3, 3] - P[-1, :3, 3]) < 0.01
    centre = np.array(source.scene.size[:2]) / 2
    assert np.linalg.norm(P[:, :2, 3] - centre, axis=1).max() < 1.2
    assert len(source.scene.boxes) >= len(type(source.scene).room(0).boxes) + 10  # the desk and its clutter
    frame = source.render(100)
    assert np.median(frame.depth_m[frame.depth_m > 0]) < 1.3


def test_an_exposure_blurs_a_moving_camera_along_its_motion_and_not_a_still_one() -> None:
    import cv2

    def sharpness(image: np.ndarray) -> float:
        return float(cv2.Laplacian(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())

    desk = ("source.path=desk", "source.n_frames=424", "source.noise=false")
    sharp, blurred = _source(*desk).render(120), _source(*desk, "source.exposure_s=0.03").render(120)
    assert sharpness(blurred.color) < 0.6 * sharpness(sharp.color)
    assert np.array_equal(blurred.depth_m, sharp.depth_m)  # the exposure is the colour camera's
    still = ("source.translation_m=0", "source.rotation_deg=0", "source.noise=false")
    a, b = _source(*still).render(4), _source(*still, "source.exposure_s=0.03").render(4)
    assert np.abs(a.color.astype(int) - b.color.astype(int)).max() <= 1
