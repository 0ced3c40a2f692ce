"""MCAP record and replay: slamkit's format, ROS 2 bags, damaged files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slamkit.cli import main
from slamkit.core.errors import SlamkitError, SourceError
from slamkit.io.mcap_format import write_mcap
from slamkit.io.trajectory import read_tum
from slamkit.session.session import Session


def _source(path, *overrides):
    return Session.open(path, overrides=[*overrides]).source()


@pytest.fixture(scope="module")
def recorded(small_tum, tmp_path_factory):
    """The 12-frame synthetic TUM folder recorded to MCAP, lossless (PNG colour, PNG depth: raw depth, the default, is
    recorded by the other tests)."""
    out = tmp_path_factory.mktemp("mcap") / "room.mcap"
    assert main(["record", str(small_tum), "--out", str(out), "--color-format", "png", "--depth-format", "png",
                 "-q"]) == 0
    return out


def test_tum_folder_and_its_recording_give_the_same_trajectory(small_tum, recorded, tmp_path):
    assert main(["run", str(small_tum), "-o", str(tmp_path / "a"), "-q"]) == 0
    assert main(["run", str(recorded), "-o", str(tmp_path / "b"), "-q"]) == 0
    ta, Ta = read_tum(tmp_path / "a" / "trajectory.txt")
    tb, Tb = read_tum(tmp_path / "b" / "trajectory.txt")
    np.testing.assert_allclose(ta, tb, atol=1e-6)
    # the frames are bit-identical (test_frames_round_trip); small-gicp's two threads reduce in a varying
    # order, so two runs of the same input agree to float noise, not to the last bit
    np.testing.assert_allclose(Ta, Tb, atol=1e-5)
    stats = json.loads((tmp_path / "b" / "stats.json").read_text())
    assert stats["evaluation"]["ate"]["n_pairs"] == 12  # ground truth travelled in the recording


def _replays_as_its_folder(folder, tmp_path):
    """The folder and its lossless recording run to the same trajectory file (both stamp frames by their depth)."""
    rec = tmp_path / "rec.mcap"
    assert main(["record", str(folder), "--out", str(rec), "--color-format", "png", "-q"]) == 0
    assert main(["run", str(folder), "-o", str(tmp_path / "folder"), "-q"]) == 0
    assert main(["run", str(rec), "-o", str(tmp_path / "mcap"), "-q"]) == 0
    a, b = ((tmp_path / d / "trajectory.txt").read_text() for d in ("folder", "mcap"))
    assert a.splitlines()[1:] and a == b


def test_a_recording_with_colour_and_depth_stamps_apart_replays_as_its_folder(small_tum, tmp_path):
    import shutil

    folder = tmp_path / "apart"
    shutil.copytree(small_tum, folder)
    lines = (folder / "depth.txt").read_text().splitlines()
    shifted = [f"{float(t) + 0.012:.6f} {name}" for t, name in (line.split() for line in lines if not line.startswith("#"))]
    (folder / "depth.txt").write_text("\n".join(shifted) + "\n")  # depth stamped 12 ms after colour, as a Kinect does
    _replays_as_its_folder(folder, tmp_path)


@pytest.mark.slow
def test_a_recording_of_a_real_sequence_replays_as_its_folder(tmp_path):
    from conftest import real_sequence

    _replays_as_its_folder(real_sequence("tum_fr1_xyz_head150"), tmp_path)


def test_frames_round_trip(small_tum, recorded):
    tum = list(Session.open(small_tum).source().frames())
    src = _source(recorded)
    mc = list(src.frames())
    assert len(mc) == len(tum) == 12
    for a, b in zip(tum, mc):
        assert np.array_equal(a.color, b.color)
        assert np.array_equal(a.depth_m, b.depth_m)  # depth kept in the sensor's unit (TUM: 1/5000 m)
        assert abs(a.timestamp - b.timestamp) < 1e-6
    assert mc[0].camera.fx == tum[0].camera.fx and mc[0].camera.width == 320
    assert len(src.ground_truth()) == 12


def test_the_depth_sensor_calibration_travels_with_the_recording(small_tum, tmp_path):
    import shutil

    import yaml

    calibrated = tmp_path / "calibrated"
    shutil.copytree(small_tum, calibrated)
    cam = yaml.safe_load((calibrated / "camera.yaml").read_text())
    (calibrated / "camera.yaml").write_text(yaml.safe_dump({**cam, "disparity_gradient": [0.03, -0.01]}))
    out = tmp_path / "calibrated.mcap"
    assert main(["record", str(calibrated), "--out", str(out), "--color-format", "png", "-q"]) == 0
    tum = next(iter(Session.open(calibrated).source().frames()))
    mc = next(iter(_source(out).frames()))
    assert mc.camera.disparity_gradient == tum.camera.disparity_gradient == (0.03, -0.01)
    assert np.array_equal(mc.depth_m, tum.depth_m)  # recorded as read; the pipeline applies the calibration once


def test_each_image_keeps_its_stamp_and_the_depth_latency_pairs_by_capture_time(small_tum, tmp_path):
    import shutil

    lagging = tmp_path / "lagging"
    shutil.copytree(small_tum, lagging)
    lines = (small_tum / "depth.txt").read_text().splitlines()
    (lagging / "depth.txt").write_text("".join(  # every depth image stamped 25 ms after it was taken
        (f"{float(ln.split()[0]) + 0.025:.6f} {ln.split()[1]}" if not ln.startswith("#") else ln) + "\n" for ln in lines))
    out = tmp_path / "lagging.mcap"
    assert main(["record", str(lagging), "--out", str(out), "--color-format", "png", "-q",
                 "--set", "source.depth_latency_s=0.025"]) == 0
    tum = list(Session.open(small_tum).source().frames())
    # (the recording says the latency it was recorded with; paired by the stamps alone, each colour image meets
    # the previous one's depth, 8 ms away)
    assert _source(out).known_depth_latency() == pytest.approx(0.025)
    by_stamp = list(_source(out, "source.depth_latency_s=0").frames())
    assert len(by_stamp) == 11 and np.array_equal(by_stamp[0].depth_m, tum[0].depth_m)
    assert np.array_equal(by_stamp[0].color, tum[1].color)
    paired = list(_source(out).frames())
    assert len(paired) == 12
    for a, b in zip(tum, paired):
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth_m, b.depth_m)
        assert b.depth_stamp == pytest.approx(a.timestamp + 0.025, abs=1e-6)  # as recorded
        assert b.color_stamp == pytest.approx(a.timestamp, abs=1e-6)


def test_raw_16uc1_depth_and_jpeg_colour(small_tum, tmp_path):
    out = tmp_path / "raw.mcap"
    src = Session.open(small_tum).source()
    rec = write_mcap(src.frames(), out, src.ground_truth(), color_format="jpeg", depth_format="raw")
    assert rec.frames == 12 and rec.bytes_depth == 12 * 320 * 240 * 2
    frames = list(_source(out).frames())
    first = next(iter(src.frames()))
    np.testing.assert_allclose(frames[0].depth_m, first.depth_m, atol=0.0006)
    assert np.abs(frames[0].color.astype(int) - first.color).mean() < 6  # lossy but close


def test_truncated_file_keeps_the_frames_before_the_damage(recorded, tmp_path, capsys):
    data = recorded.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "run"
    assert main(["run", str(cut), "-o", str(out), "-q"]) == 0  # the frames before the cut are a run
    err = capsys.readouterr().err.strip()
    assert "cut.mcap: damaged or cut short after frame" in err and len(err.splitlines()) == 1
    stats = json.loads((out / "stats.json").read_text())
    assert 2 <= stats["frames"] < 12 and any("cut short" in w for w in stats["warnings"])
    t, _ = read_tum(out / "trajectory.txt")
    assert len(t) == stats["tracked"]
    # source.on_error=stop: the damage ends the run, in one line, with the frames before it on disk
    assert main(["run", str(cut), "-o", str(tmp_path / "stop"), "-q", "--set", "source.on_error=stop"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cut.mcap: damaged or cut short after frame" in err and len(err.splitlines()) == 1
    assert json.loads((tmp_path / "stop" / "stats.json").read_text())["frames"] == stats["frames"]


def test_a_damaged_chunk_costs_only_its_own_frames(recorded, tmp_path):
    data = bytearray(recorded.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)  # zero a stretch inside a compressed chunk
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    src = _source(bad)
    frames = list(src.frames())
    whole = [f.timestamp for f in _source(recorded).frames()]
    assert 0 < len(frames) < 12 and frames[-1].timestamp == whole[-1]  # the frames after the damaged chunk are read
    assert [w for w in src.warnings if "crc.mcap: the messages logged from" in w and "are damaged" in w], src.warnings
    with pytest.raises(SourceError, match="crc.mcap: the messages logged from .* are damaged"):
        list(_source(bad, "source.on_error=stop").frames())


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap")
    with pytest.raises(SourceError, match="not an MCAP file"):
        _source(p)


def test_missing_calibration_and_wrong_topic(small_tum, tmp_path):
    from slamkit.io.mcap_format import CALIBRATION_TOPIC, McapRecorder

    out = tmp_path / "nocal.mcap"
    frames = list(Session.open(small_tum).source().frames())[:3]
    rec = McapRecorder(out)
    write = rec._writer.write_message
    rec._writer.write_message = lambda topic, *a, **k: None if topic == CALIBRATION_TOPIC else write(topic, *a, **k)
    for f in frames:
        rec.write_frame(f)
    rec.close()
    with pytest.raises(SourceError, match="no calibration before frame 0"):
        list(_source(out).frames())
    frames_ok = list(_source(out, f"source.camera={small_tum / 'camera.yaml'}").frames())
    assert len(frames_ok) == 3 and frames_ok[0].camera.fx == 262.5
    with pytest.raises(SourceError, match="do not fit the camera .*the camera 640x480"):  # a camera of another size is wrong
        list(_source(out, "source.camera=ros_default").frames())
    with pytest.raises(SourceError, match="no topic '/nope'"):
        _source(out, "source.color_topic=/nope")


IMAGE_MSG = """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

CAMERA_INFO_MSG = """std_msgs/Header header
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9] k
float64[9] r
float64[12] p
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/RegionOfInterest
uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify
"""


def _ros2_bag(small_tum, out, depth_encoding="16UC1", n=4):
    """A ROS 2 bag of the folder's first ``n`` frames: sensor_msgs Image (rgb8, and the depth) and CameraInfo."""
    from mcap_ros2.writer import Writer

    frames = list(Session.open(small_tum).source().frames())[:n]
    with open(out, "wb") as fh:
        w = Writer(fh)
        img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_MSG)
        info = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_MSG)
        for f in frames:
            sec, ns = int(f.timestamp), round((f.timestamp % 1) * 1e9)
            header = {"stamp": {"sec": sec, "nanosec": ns}, "frame_id": "cam"}
            t_ns = sec * 10**9 + ns
            cam = f.camera
            w.write_message("/camera/camera_info", info, {
                "header": header, "height": cam.height, "width": cam.width, "distortion_model": "plumb_bob",
                "d": [0.0] * 5, "k": cam.K.ravel().tolist(), "r": np.eye(3).ravel().tolist(),
                "p": [cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0], "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}, log_time=t_ns)
            rgb = f.color[..., ::-1]
            w.write_message("/camera/color/image_raw", img, {
                "header": header, "height": cam.height, "width": cam.width, "encoding": "rgb8", "is_bigendian": 0,
                "step": cam.width * 3, "data": rgb.tobytes()}, log_time=t_ns)
            if depth_encoding == "16UC1":
                d = np.round(f.depth_m * 1000).astype("<u2")
                step = cam.width * 2
            else:
                d = f.depth_m.astype("<f4")
                step = cam.width * 4
            w.write_message("/camera/depth/image_rect_raw", img, {
                "header": header, "height": cam.height, "width": cam.width, "encoding": depth_encoding,
                "is_bigendian": 0, "step": step, "data": d.tobytes()}, log_time=t_ns + 3_000_000)
        w.finish()
    return frames


@pytest.mark.parametrize("depth_encoding", ["16UC1", "32FC1"])
def test_ros2_bag_with_sensor_msgs(small_tum, tmp_path, depth_encoding):
    out = tmp_path / "ros2.mcap"
    frames = _ros2_bag(small_tum, out, depth_encoding)
    src = _source(out)
    assert src.topics["color"] == "/camera/color/image_raw" and src.topics["depth"] == "/camera/depth/image_rect_raw"
    got = list(src.frames())
    assert len(got) == 4
    assert np.array_equal(got[0].color, frames[0].color)
    np.testing.assert_allclose(got[0].depth_m, frames[0].depth_m, atol=0.0006)
    assert got[0].camera.fx == pytest.approx(frames[0].camera.fx)
    assert "no depth model recorded" in src.camera_choice.origin  # and the run says so at its start


@pytest.mark.parametrize("kept", [0.5, 0.9, 0.99])
def test_a_ros2_bag_cut_short_gives_its_frames_without_topics_named(small_tum, tmp_path, kept):
    """A bag cut while recording has no summary: its topics come from the channel records in its data."""
    out = tmp_path / "ros2.mcap"
    _ros2_bag(small_tum, out, n=12)
    cut = tmp_path / "cut.mcap"
    data = out.read_bytes()
    cut.write_bytes(data[: int(len(data) * kept)])
    src = _source(cut)
    assert src.topics["depth"] == "/camera/depth/image_rect_raw"
    got = [f for f in src.frames() if hasattr(f, "color")]
    assert len(got) >= int(12 * kept) - 2, len(got)
    assert any("cut short" in w for w in src.warnings) or len(got) == 12


def test_a_depth_model_joins_a_ros2_bags_calibration(small_tum, tmp_path):
    out = tmp_path / "ros2.mcap"
    frames = _ros2_bag(small_tum, out)
    src = _source(out, "source.depth_model=freiburg1")
    cam = next(iter(src.frames())).camera
    assert cam.fx == pytest.approx(frames[0].camera.fx)  # the recorded intrinsics
    assert cam.depth_readout_s == pytest.approx(1 / 30) and cam.disparity_gradient == (0.0299, -0.0017)  # the model's
    assert "freiburg1" in src.camera_choice.origin


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_recordings_fail_only_with_slamkit_errors(recorded, tmp_path, data):
    blob = bytearray(recorded.read_bytes()[:200_000])
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(blob) - 1))
        blob[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(8, len(blob)))
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(bytes(blob[:cut]))
    try:
        src = _source(path)
        for _ in src.frames():
            pass
        src.ground_truth()
    except SlamkitError:
        pass


@pytest.mark.parametrize("suffix", [".mcap", ""])
def test_a_recording_says_the_depth_latency_its_source_knew(tmp_path, suffix):
    """A synthetic scene knows its depth latency; its recording (MCAP or TUM folder) says it, so that a run of it
    pairs by capture time without estimating; a recording of a source that does not know it says nothing."""
    lagging = tmp_path / f"lagging{suffix}"
    sets = [f"--set=source.{kv}" for kv in ("type=synthetic", "width=160", "height=120", "n_frames=3", "depth_latency_s=0.01")]
    assert main(["record", "-q", *sets, "--out", str(lagging)]) == 0
    source = Session.open(lagging).source()
    assert source.depth_latency_given and source.depth_latency_s == pytest.approx(0.01)
    again = tmp_path / f"again{suffix}"  # (the TUM source knows it now: from the camera file or the metadata)
    assert main(["record", "-q", str(lagging), "--out", str(again)]) == 0
    assert Session.open(again).source().known_depth_latency() == pytest.approx(0.01)
