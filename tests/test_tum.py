from __future__ import annotations

import numpy as np
import pytest
from conftest import real_sequence

from slamkit.core.camera import KNOWN_CAMERAS
from slamkit.core.errors import SourceError
from slamkit.session.session import Session


def _tum(path, *overrides):
    return Session.open(None, overrides=["source.type=tum", f"source.path={path}", *overrides]).source()


def test_reads_folder_written_by_slamkit(small_tum):
    src = _tum(small_tum)
    assert len(src) == 12
    frames = list(src.frames())
    assert frames[0].depth_m.dtype == np.float32 and frames[0].color.shape == (240, 320, 3)
    assert src.camera.width == 320  # from camera.yaml
    gt = src.ground_truth()
    assert len(gt) == 12 and abs(gt[0].timestamp - frames[0].timestamp) < 1e-6


def test_association_uses_nearest_stamp_within_tolerance(tmp_path):
    import cv2

    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rgb_t = [1.000, 1.033, 1.066, 1.200]
    depth_t = [0.990, 1.030, 1.045, 1.071]  # 1.200 has no depth within 0.02 s
    for t in rgb_t:
        cv2.imwrite(str(tmp_path / "rgb" / f"{t:.3f}.png"), np.zeros((480, 640, 3), np.uint8))
    for t in depth_t:
        cv2.imwrite(str(tmp_path / "depth" / f"{t:.3f}.png"), np.full((480, 640), 5000, np.uint16))
    (tmp_path / "rgb.txt").write_text("# comment\n" + "".join(f"{t:.3f} rgb/{t:.3f}.png\n" for t in rgb_t))
    (tmp_path / "depth.txt").write_text("".join(f"{t:.3f} depth/{t:.3f}.png\n" for t in reversed(depth_t)))
    src = _tum(tmp_path, "source.camera=freiburg1")
    pairs = [(p[1], p[2]) for p in src._pairs]
    assert pairs == [("rgb/1.000.png", "depth/0.990.png"), ("rgb/1.033.png", "depth/1.030.png"),
                     ("rgb/1.066.png", "depth/1.071.png")]
    f = next(iter(src.frames()))
    assert f.depth_m[0, 0] == pytest.approx(1.0)  # 5000 / 5000 m
    assert src.camera == KNOWN_CAMERAS["freiburg1"]


def test_depth_latency_pairs_colour_and_depth_by_capture_time(tmp_path):
    import cv2

    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rgb_t = [1.000, 1.033, 1.066, 1.100]
    depth_t = [t + 0.025 for t in rgb_t]  # each depth image stamped 25 ms after it was taken with its colour
    for t in rgb_t:
        cv2.imwrite(str(tmp_path / "rgb" / f"{t:.3f}.png"), np.zeros((480, 640, 3), np.uint8))
    for t in depth_t:
        cv2.imwrite(str(tmp_path / "depth" / f"{t:.3f}.png"), np.full((480, 640), 5000, np.uint16))
    (tmp_path / "rgb.txt").write_text("".join(f"{t:.3f} rgb/{t:.3f}.png\n" for t in rgb_t))
    (tmp_path / "depth.txt").write_text("".join(f"{t:.3f} depth/{t:.3f}.png\n" for t in depth_t))
    by_stamp = [(f.meta["rgb"], f.meta["depth"]) for f in _tum(tmp_path, "source.camera=freiburg1").frames()]
    # by stamps, each colour image gets the previous one's depth (8 ms away) and the first none
    assert by_stamp == [(f"rgb/{a:.3f}.png", f"depth/{b:.3f}.png") for a, b in zip(rgb_t[1:], depth_t)]
    frames = list(_tum(tmp_path, "source.camera=freiburg1", "source.depth_latency_s=0.025").frames())
    assert [(f.meta["rgb"], f.meta["depth"]) for f in frames] == [
        (f"rgb/{a:.3f}.png", f"depth/{b:.3f}.png") for a, b in zip(rgb_t, depth_t)]
    assert [f.timestamp for f in frames] == pytest.approx(rgb_t)  # the depth's capture time
    assert [f.depth_stamp for f in frames] == pytest.approx(depth_t)  # as recorded
    assert [f.color_stamp for f in frames] == pytest.approx(rgb_t)


def test_missing_lists_and_folder(tmp_path):
    with pytest.raises(SourceError, match="rgb.txt is missing"):
        _tum(tmp_path)
    with pytest.raises(SourceError, match="does not exist"):
        _tum(tmp_path / "nope")


@pytest.mark.parametrize("name", ["tum_fr1_xyz_head150", "tum_fr1_rpy_head150"])
def test_real_sequences(name):
    path = real_sequence(name)
    src = _tum(path)
    assert src.camera == KNOWN_CAMERAS["freiburg1"]  # detected from the folder name
    assert 140 <= len(src) <= 150
    f = next(iter(src.frames()))
    assert f.color.shape == (480, 640, 3)
    valid = f.depth_m[f.depth_m > 0]
    assert 0.3 < np.median(valid) < 4.0  # metres, so the 5000 scale was applied
    gt = src.ground_truth()
    assert len(gt) > 300  # 100 Hz motion capture
