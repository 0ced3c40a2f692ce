"""Live views (issue 21): a real WebSocket client on a live run's Foxglove server, and a Rerun recording read back."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import slamkit
from slamkit.testing import foxglove_subscribe

pytest.importorskip("foxglove")
pytest.importorskip("websockets")


class FoxgloveClient:
    """Subscribes to every channel a Foxglove server advertises and keeps every message (topic, payload)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.channels: dict[int, dict[str, Any]] = {}
        self.messages: list[tuple[str, bytes]] = []
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        def subscribed(channels: dict[int, dict[str, Any]]) -> None:
            self.channels = dict(channels)
            self.subscribed.set()

        foxglove_subscribe(self.port, self._stop, lambda c, payload: self.messages.append((c["topic"], payload)),
                           subscribed)

    def of(self, topic: str) -> list[bytes]:
        return [p for t, p in self.messages if t == topic]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def test_a_client_sees_a_live_run_in_foxglove(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from slamkit.view import LiveView
    from slamkit.view.foxglove_view import FoxgloveBackend

    backend = FoxgloveBackend("127.0.0.1", 0)
    client = FoxgloveClient(backend.port)
    assert client.subscribed.wait(10)
    time.sleep(0.3)  # the subscriptions reach the server
    view = LiveView(backend, queue=1000)
    session = slamkit.Session.open(slamkit.open_recording())
    result = session.run(tmp_path / "run", observers=[view])
    view.drain()
    time.sleep(0.5)
    client.close()
    view.close()
    topics = {c["topic"] for c in client.channels.values()}
    wanted = {"/camera/color", "/camera/annotations", "/camera/depth", "/tf", "/trajectory", "/graph", "/map",
              "/ground_truth", "/floorplan", "/status", "/log"}
    assert wanted <= topics
    assert {t for t, _ in client.messages} >= wanted
    # the camera poses are the odometry trajectory, frame for frame
    cams = []
    for payload in client.of("/tf"):
        msg = FrameTransforms.FromString(payload)
        cams += [(tf.timestamp.seconds + tf.timestamp.nanos * 1e-9, tf.translation) for tf in msg.transforms
                 if tf.parent_frame_id == "slamkit_map" and tf.child_frame_id == "camera"]
    odom = np.loadtxt(tmp_path / "run" / "trajectory_odometry.txt")
    live = cams[:len(odom)]  # the last one repeats the optimized last pose
    assert len(live) == result.tracked == len(odom)
    assert np.allclose([t for t, _ in live], odom[:, 0], atol=1e-6)
    assert np.allclose([[p.x, p.y, p.z] for _, p in live], odom[:, 1:4], atol=1e-9)
    cloud = PointCloud.FromString(client.of("/map")[-1])
    assert cloud.point_stride == 16 and len(cloud.data) // 16 > 1000
    graph = SceneUpdate.FromString(client.of("/graph")[-1])
    assert graph.entities[0].lines  # the odometry edges between the keyframes
    status = json.loads(client.of("/status")[-1])
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert status["finished"] and (status["frames"], status["tracked"], status["lost"]) == (
        stats["frames"], stats["tracked"], stats["lost"])
    assert view.dropped == 0


def read_rrd(rrd: Path) -> Any:
    import rerun as rr

    with rr.server.Server(datasets={"run": [str(rrd)]}) as server:
        catalog = server.client()
        dataset = catalog.get_dataset("run")
        return dataset.reader(index="frame").to_arrow_table()


def test_a_saved_rerun_recording_reads_back(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    rrd = tmp_path / "x.rrd"
    cmd = [sys.executable, "-m", "slamkit.cli", "run", "-o", str(tmp_path / "run"), "-q", "--view", "rerun",
           "--save", str(rrd)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["view"]["dropped"] == 0
    table = read_rrd(rrd)
    cols = table.column_names
    poses = [v for v in table.column("/world/camera:Transform3D:translation").to_pylist() if v]
    assert len(poses) == stats["tracked"]
    odom = np.loadtxt(tmp_path / "run" / "trajectory_odometry.txt")
    assert np.allclose(np.array([p[0] for p in poses]), odom[:, 1:4], atol=1e-6)
    images = [v for v in table.column("/world/camera/image/rgb:EncodedImage:blob").to_pylist() if v]
    assert len(images) == stats["frames"]
    maps = [v for v in table.column("/world/map:Points3D:positions").to_pylist() if v]
    assert maps and len(maps[-1]) > 1000
    assert "/world/camera/image/depth:DepthImage:buffer" in cols and "/world/graph/odometry:LineStrips3D:strips" in cols


def test_view_options_are_checked(tmp_path: Path) -> None:
    run = [sys.executable, "-m", "slamkit.cli", "run", "-o", str(tmp_path / "r"), "-q"]
    for extra, says in ((["--save", "x.rrd"], "go with --view rerun"), (["--view", "foxglove", "--save", "x.rrd"],
                                                                       "use --view rerun"),
                        (["--view", "rerun"], "no display here")):
        done = subprocess.run([*run, *extra], capture_output=True, text=True, timeout=120,
                              env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
        assert done.returncode == 2 and says in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_slamkit_view_browses_a_finished_run(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    result = slamkit.run(output=tmp_path / "run")
    rrd = tmp_path / "b.rrd"
    view = [sys.executable, "-m", "slamkit.cli", "view"]
    done = subprocess.run([*view, str(tmp_path / "run"), "--view", "rerun", "--save", str(rrd)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    table = read_rrd(rrd)
    poses = [v for v in table.column("/world/camera:Transform3D:translation").to_pylist() if v]
    assert len(poses) == result.tracked
    for column in ("/world/trajectory:LineStrips3D:strips", "/world/ground_truth:LineStrips3D:strips",
                   "/world/graph/odometry:LineStrips3D:strips", "/floorplan:Image:buffer", "/status/ms/total:Scalars:scalars"):
        assert any(table.column(column).to_pylist()), column
    maps = [v for v in table.column("/world/map:Points3D:positions").to_pylist() if v]
    assert len(maps[-1]) == result.stats["mapping"]["map_points"]
    missing = subprocess.run([*view, str(tmp_path / "nothing"), "--view", "rerun", "--save", str(rrd)],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and "not a run folder" in missing.stderr and "Traceback" not in missing.stderr


def test_the_run_mcap_ends_with_the_optimized_trajectory_under_consistent_frames(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    result = slamkit.run(output=tmp_path / "run", overrides=["sinks=[{type: mcap_output}]"])
    by_topic: dict[str, list[Any]] = {}
    with open(tmp_path / "run" / "run.mcap", "rb") as fh:
        for _, channel, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append(msg)
    poses = by_topic["/slamkit/pose"]
    assert {(m.parent_frame_id, m.child_frame_id) for m in poses} == {("slamkit_map", "camera")}
    assert len(poses) == result.tracked + 1  # the odometry, then the optimized last pose
    (trajectory,) = by_topic["/slamkit/trajectory"]
    opt = np.loadtxt(tmp_path / "run" / "trajectory.txt")
    assert trajectory.frame_id == "slamkit_map" and len(trajectory.poses) == len(opt)
    assert np.allclose([[p.position.x, p.position.y, p.position.z] for p in trajectory.poses], opt[:, 1:4], atol=1e-9)
    (alignment,) = by_topic["/slamkit/alignment"]  # the sample has ground truth
    assert (alignment.parent_frame_id, alignment.child_frame_id) == ("world", "slamkit_map")
    clouds = by_topic["/slamkit/keyframe_cloud"]
    n_kf = result.stats["mapping"]["keyframes"]
    assert [c.frame_id for c in clouds] == [f"keyframe_{k}" for k in range(n_kf)]
    final = {m.child_frame_id: m for m in by_topic["/slamkit/keyframes"][-n_kf:]}
    g2o = [line.split() for line in (tmp_path / "run" / "keyframes.g2o").read_text().splitlines()
           if line.startswith("VERTEX_SE3:QUAT")]
    for v in g2o:
        t = final[f"keyframe_{v[1]}"].translation
        assert np.allclose([t.x, t.y, t.z], [float(x) for x in v[2:5]], atol=1e-5)
