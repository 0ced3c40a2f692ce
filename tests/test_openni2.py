"""OpenNI2 source: everything that can be tested without a sensor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from slamkit_plugins.sources.openni2_source import default_library_dir, frame_from_openni

from slamkit.core.errors import SourceError
from slamkit.testing import resolve

openni2 = pytest.importorskip("openni.openni2", reason="pip install openni")


def _build(*overrides):
    return resolve(["source.type=openni2", *overrides]).build_source()


class FakeFrame:
    def __init__(self, buf, w, h, stride, timestamp_us, index=0):
        self._buf, self.width, self.height, self.stride = buf, w, h, stride
        self.timestamp, self.frameIndex = timestamp_us, index

    def get_buffer_as_uint16(self):
        return self._buf.view(np.uint16)

    def get_buffer_as_uint8(self):
        return self._buf.view(np.uint8)


def _fake_pair(w=64, h=48, t_us=1_000_000, pad=8):
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 4000, (h, w + pad)).astype(np.uint16)  # rows padded: stride > width
    rgb = rng.integers(0, 255, (h, (w + pad) * 3)).astype(np.uint8)
    return (FakeFrame(depth.ravel(), w, h, (w + pad) * 2, t_us), FakeFrame(rgb.ravel(), w, h, (w + pad) * 3, t_us),
            depth[:, :w], rgb[:, : w * 3].reshape(h, w, 3))


def test_frame_conversion_handles_strides_units_and_colour_order():
    from slamkit.core.camera import KNOWN_CAMERAS

    d, c, depth, rgb = _fake_pair()
    f = frame_from_openni(d, c, KNOWN_CAMERAS["ros_default"], 3)
    assert f.depth_m.shape == (48, 64) and f.depth_m.dtype == np.float32
    np.testing.assert_allclose(f.depth_m, depth * 0.001, rtol=1e-6)
    assert np.array_equal(f.color, rgb[..., ::-1])  # RGB888 -> BGR
    assert f.timestamp == pytest.approx(1.0) and f.index == 3


class FakeStream:
    def __init__(self, frames, fov=(1.0227, 0.7505)):
        self.frames, self.fov, self.started = list(frames), fov, False

    def set_video_mode(self, mode):
        self.mode = mode

    def get_video_mode(self):
        return openni2.VideoMode(pixelFormat=openni2.PIXEL_FORMAT_DEPTH_1_MM, resolutionX=64, resolutionY=48, fps=30)

    def get_horizontal_fov(self):
        return self.fov[0]

    def get_vertical_fov(self):
        return self.fov[1]

    def start(self):
        self.started = True

    def stop(self):
        self.started = False

    def read_frame(self):
        if not self.frames:
            raise RuntimeError("device unplugged")
        return self.frames.pop(0)

    def get_number_of_frames(self):
        return 10**9


class FakeDevice:
    def __init__(self, n=3):
        pairs = [_fake_pair(t_us=1_000_000 + 33_333 * k)[:2] for k in range(n)]
        self.depth = FakeStream([p[0] for p in pairs])
        self.color = FakeStream([p[1] for p in pairs])
        self.registration = None

    def create_depth_stream(self):
        return self.depth

    def create_color_stream(self):
        return self.color

    def is_image_registration_mode_supported(self, mode):
        return True

    def set_image_registration_mode(self, mode):
        self.registration = mode

    def set_depth_color_sync_enabled(self, on):
        self.sync = on

    def close(self):
        pass


def test_live_device_path_through_the_bindings_frame_api(monkeypatch, tmp_path):
    device = FakeDevice()
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "libOpenNI2.so").write_bytes(b"")
    monkeypatch.setattr(openni2, "initialize", lambda path: None)
    monkeypatch.setattr(openni2.Device, "open_any", staticmethod(lambda: device))
    monkeypatch.setattr(openni2, "wait_for_any_stream", lambda streams, timeout=None: None)
    src = _build(f"source.library_dir={lib}")
    it = src.frames()
    frames = [next(it) for _ in range(3)]
    with pytest.raises(SourceError, match="reading frame 3 failed: device unplugged"):  # the sensor went away
        next(it)
    assert device.registration == openni2.IMAGE_REGISTRATION_DEPTH_TO_COLOR and device.sync
    cam = frames[0].camera
    assert cam.width == 64 and cam.fx == pytest.approx(32 / np.tan(1.0227 / 2))
    assert cam.depth_readout_s == pytest.approx(1 / 30)  # a PrimeSense rolling shutter over the 30 Hz frame
    assert frames[1].timestamp - frames[0].timestamp == pytest.approx(0.033333, abs=1e-6)


def test_missing_library_names_the_folder_and_the_fix(tmp_path):
    with pytest.raises(SourceError, match=r"no libOpenNI2.so in .*apt-get install libopenni2-0"):
        _build(f"source.library_dir={tmp_path}")


@pytest.mark.skipif(not (Path(default_library_dir()) / "libOpenNI2.so").exists(),
                    reason="Debian's libopenni2-0/libopenni2-dev not installed (.ci/run installs them)")
def test_real_library_initializes_and_reports_no_device():
    with pytest.raises(SourceError, match="no devices found; plug in the sensor"):
        _build()
    assert openni2.is_initialized()


@pytest.mark.skipif(not (Path(default_library_dir()) / "libOpenNI2.so").exists(),
                    reason="Debian's libopenni2-0/libopenni2-dev not installed (.ci/run installs them)")
def test_a_run_without_its_device_writes_nothing(tmp_path, capsys):
    from slamkit.cli import main

    assert main(["run", "--set", "source.type=openni2", "-o", str(tmp_path / "run")]) == 2
    assert "no devices found" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # no folder with a config and an empty log


def test_oni_files_are_detected(tmp_path, catalog):
    from slamkit.session.recording import detect_source

    p = tmp_path / "capture.oni"
    p.write_bytes(b"\0" * 16)
    assert detect_source(catalog, p) == "openni2"


def test_live_source_drops_stale_frames_and_the_run_reports_them(monkeypatch, tmp_path):
    """While a frame is processed the sensor keeps producing; the source skips what queued up."""
    device = FakeDevice(n=6)
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "libOpenNI2.so").write_bytes(b"")
    waiting = iter([None, "ready", "ready", None, None, None, None, None])  # two frames queued before frame 1
    monkeypatch.setattr(openni2, "initialize", lambda path: None)
    monkeypatch.setattr(openni2.Device, "open_any", staticmethod(lambda: device))
    monkeypatch.setattr(openni2, "wait_for_any_stream", lambda streams, timeout=None: next(waiting, None))
    src = _build(f"source.library_dir={lib}")
    it = src.frames()
    f0, f1 = next(it), next(it)
    assert f0.meta["dropped_before"] == 0 and f1.meta["dropped_before"] == 2
    assert f1.timestamp - f0.timestamp == pytest.approx(3 * 0.033333, abs=1e-5)  # frames 1 and 2 were skipped
