"""The server's bookkeeping of robots with a fake Zenoh session (no network): a robot's thread is given back when it
has been quiet, the robots served at once are bounded, and a peer inventing names cannot flood the log."""

from __future__ import annotations

import json
import queue
import threading
import time
from pathlib import Path
from typing import Any

import pytest

import slamkit
from slamkit.network import server as server_module
from slamkit.network.server import Server


class _Entity:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def undeclare(self) -> None:
        pass

    def put(self, payload: bytes) -> None:
        self.sent.append(payload)


class _Sample:
    def __init__(self, key: str, payload: bytes = b"", kind: str = "SampleKind.PUT") -> None:
        self.key_expr, self.kind = key, kind
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()


class FakeZenoh:
    """Enough of a Zenoh session for ``Server``: subscriptions kept by key, publishers that drop what they get."""

    def __init__(self) -> None:
        self.subs: dict[str, Any] = {}
        self.publishers: dict[str, _Entity] = {}

    def declare_subscriber(self, key: str, callback: Any, **kw: Any) -> _Entity:
        self.subs[key] = callback
        return _Entity()

    def liveliness(self) -> FakeZenoh:
        return self

    def declare_token(self, key: str) -> _Entity:
        return _Entity()

    def declare_publisher(self, key: str, **kw: Any) -> _Entity:
        self.publishers[key] = _Entity()
        return self.publishers[key]

    def declare_queryable(self, key: str, callback: Any) -> _Entity:
        return _Entity()

    def get(self, key: str, timeout: float) -> list[Any]:
        return []

    def send(self, robot: str, what: str, payload: bytes) -> None:
        self.subs[f"slamkit/*/{what}"](_Sample(f"slamkit/{robot}/{what}", payload))


def _threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("slamkit-robot-")]


def _until(condition: Any, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def config() -> Any:
    return slamkit.Session.open(None).config


def test_a_quiet_robot_gives_its_thread_back_and_comes_back_as_new(config: Any, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(server_module, "RETIRE_S", 0.3)
    z = FakeZenoh()
    server = Server(z, config, tmp_path / "srv", log=lambda line: None)
    try:
        for i in range(5):
            z.send(f"r{i}", "end", b'{"stream": "none"}')  # a message, and no run
        assert len(server.robots) == 5 and len(_threads()) == 5
        assert _until(lambda: not server.robots and not _threads())  # each robot's thread ended
        z.send("r0", "end", b'{"stream": "none"}')
        assert list(server.robots) == ["r0"] and _threads() == ["slamkit-robot-r0"]
    finally:
        server.close()
    assert _threads() == []


def test_the_robots_served_at_once_are_bounded_and_refusals_are_not_a_flood(config: Any, tmp_path: Path) -> None:
    z = FakeZenoh()
    lines: list[str] = []
    server = Server(z, config, tmp_path / "srv", log=lines.append, max_robots=3)
    try:
        for i in range(5):
            z.send(f"r{i}", "end", b"{}")
        assert sorted(server.robots) == ["r0", "r1", "r2"]
        assert any("robot 'r3': 3 robots are served already" in line for line in lines)
        for i in range(500):  # a peer that invents names
            z.send(f"bad.{i}", "frame", b"")
        assert server.refused == 502 and len(lines) <= server_module.SAID_REFUSALS + 1
        assert len(_threads()) == 3
    finally:
        server.close()


def test_a_view_that_cannot_open_leaves_the_robot_mapped(config: Any, tmp_path: Path) -> None:
    from slamkit.core.errors import ConfigError
    from slamkit.network.wire import camera_message, encode_frame

    def no_view(name: str) -> Any:
        raise ConfigError("--view foxglove: cannot serve on 127.0.0.1:8765 (address in use)")

    frames = list(slamkit.Session.open(slamkit.open_recording()).frames(limit=3, depth_model=False))
    z = FakeZenoh()
    lines: list[str] = []
    server = Server(z, config, tmp_path / "srv", log=lines.append, make_view=no_view)
    try:
        z.send("r1", "camera", camera_message("s1", frames[0].camera, "test"))
        for seq, f in enumerate(frames):
            z.send("r1", "frame", encode_frame(f, "s1", seq, time.time()))
        z.send("r1", "end", b'{"stream": "s1", "last": 2}')
        assert _until(lambda: (tmp_path / "srv" / "r1" / "stats.json").exists(), 60)
    finally:
        server.close()
    assert any("r1: no live view (--view foxglove: cannot serve" in line for line in lines)
    assert sorted(p.name for p in (tmp_path / "srv").iterdir()) == ["r1"]  # one run folder, not one per frame


def test_a_camera_the_robot_guessed_stays_a_guess_on_the_server(config: Any, tmp_path: Path) -> None:
    import json

    from slamkit.network.wire import camera_message, encode_frame

    frames = list(slamkit.Session.open(slamkit.open_recording()).frames(limit=2, depth_model=False))
    z = FakeZenoh()
    lines: list[str] = []
    server = Server(z, config, tmp_path / "srv", log=lines.append)
    try:
        z.send("r1", "camera", camera_message("s1", frames[0].camera, "test", guessed="the folder name 'fr1_desk'"))
        for seq, f in enumerate(frames):
            z.send("r1", "frame", encode_frame(f, "s1", seq, time.time()))
        z.send("r1", "end", b'{"stream": "s1", "last": 1}')
        assert _until(lambda: (tmp_path / "srv" / "r1" / "stats.json").exists(), 60)
    finally:
        server.close()
    stats = json.loads((tmp_path / "srv" / "r1" / "stats.json").read_text())
    assert stats["camera"]["guessed"] and "which guessed it: the folder name 'fr1_desk'" in stats["camera"]["origin"]
    assert any("the camera is a guess" in w for w in stats["warnings"])
    assert any("r1: warning: the camera is a guess" in line for line in lines)


def test_a_frame_numbered_far_ahead_is_refused_and_the_stream_goes_on(config: Any, tmp_path: Path) -> None:
    """One injected frame numbered 10^9 would make every later real frame a duplicate (and a reliable robot wait
    for ever): it is refused, and the real frames after it are tracked."""
    import json

    from slamkit.network.wire import camera_message, encode_frame

    frames = list(slamkit.Session.open(slamkit.open_recording()).frames(limit=4, depth_model=False))
    z = FakeZenoh()
    lines: list[str] = []
    server = Server(z, config, tmp_path / "srv", log=lines.append)
    try:
        z.send("r1", "camera", camera_message("s1", frames[0].camera, "test"))
        z.send("r1", "frame", encode_frame(frames[0], "s1", 0, time.time(), keep=True))
        z.send("r1", "frame", encode_frame(frames[1], "s1", 10**9, time.time(), keep=True))
        for seq, f in enumerate(frames[1:], 1):
            z.send("r1", "frame", encode_frame(f, "s1", seq, time.time(), keep=True))  # (each tracked)
        z.send("r1", "end", b'{"stream": "s1", "last": 3}')
        assert _until(lambda: (tmp_path / "srv" / "r1" / "stats.json").exists(), 60)
    finally:
        server.close()
    stats = json.loads((tmp_path / "srv" / "r1" / "stats.json").read_text())
    assert stats["frames"] == 4 and stats["lost"] == 0
    assert any("frame 1000000000" in line and "refused" in line for line in lines)


@pytest.mark.parametrize("keep", [False, True])
def test_a_server_behind_tracks_the_newest_frame_unless_told_to_keep_each(config: Any, tmp_path: Path, keep: bool) -> None:
    """Eight frames arrive at once: a live robot's older waiting frames are answered "skipped" and the newest is
    tracked (the pose comes back as fresh as the server can make it); a reliable robot's are all tracked."""
    import json

    from slamkit.network.wire import camera_message, encode_frame

    frames = list(slamkit.Session.open(slamkit.open_recording()).frames(limit=8, depth_model=False))
    z = FakeZenoh()
    server = Server(z, config, tmp_path / "srv", log=lambda line: None)
    try:
        z.send("r1", "camera", camera_message("s1", frames[0].camera, "test"))
        for seq, f in enumerate(frames):
            z.send("r1", "frame", encode_frame(f, "s1", seq, time.time(), keep=keep))
        z.send("r1", "end", b'{"stream": "s1", "last": 7}')
        assert _until(lambda: (tmp_path / "srv" / "r1" / "stats.json").exists(), 60)
    finally:
        server.close()
    replies = [json.loads(p) for p in z.publishers["slamkit/r1/pose"].sent]
    status = {r["seq"]: r["status"] for r in replies if "seq" in r and not r.get("final")}
    assert sorted(status) == list(range(8))  # every frame answered
    stats = json.loads((tmp_path / "srv" / "r1" / "stats.json").read_text())
    if keep:
        assert set(status.values()) == {"ok"} and stats["frames"] == 8
    else:
        skipped = [s for s, v in status.items() if v == "skipped"]
        assert skipped and status[7] == "ok" and stats["frames"] == 8 - len(skipped)
        assert stats["stream"]["skipped_newer"] == len(skipped)


def test_a_robot_reads_a_malformed_or_foreign_pose_reply_as_nothing() -> None:
    """Replies a robot cannot use (damaged, another stream's, a sequence number that is not an integer) change
    nothing it counts and raise nothing in the session's callback thread."""
    pytest.importorskip("zenoh")  # (the robot names Zenoh's reliability and congestion settings)
    from slamkit.network.robot import Streamer, StreamOptions

    z = FakeZenoh()
    streamer = Streamer(z, StreamOptions("r1"), "test")
    reply = z.subs["slamkit/r1/pose"]
    for payload in (b"\xff\xfe", b"[1, 2]", b'{"stream": "other", "final": true}',
                    *(json.dumps({"stream": streamer.stream, "seq": seq, "status": "ok"}).encode()
                      for seq in ("3", 1.5, True, [1], None, 10**30)),
                    f'{{"stream": "{streamer.stream}", "seq": Infinity}}'.encode()):
        reply(_Sample("slamkit/r1/pose", payload))
    r = streamer.report
    assert (r.answered, r.tracked, r.final) == (0, 0, None)



def test_a_robots_queue_is_bounded_in_messages_and_bytes() -> None:
    """A flood, or a few huge messages, from one robot cannot take the server's memory: the oldest go, counted, and
    the newest is always kept."""
    from slamkit.network.server import MessageQueue

    q = MessageQueue(max_items=4, max_bytes=1000)
    assert [q.offer("frame", bytes([i]) * 100) for i in range(4)] == [0, 0, 0, 0]
    assert q.offer("frame", b"x" * 100) == 1 and len(q.waiting()) == 4  # by count
    assert q.offer("frame", b"y" * 900) == 3 and [len(p) for _, p in q.waiting()] == [100, 900]  # by bytes
    assert q.offer("frame", b"z" * 5000) == 2 and [p[:1] for _, p in q.waiting()] == [b"z"]  # the newest stays
    assert q.get(timeout=0.1) == ("frame", b"z" * 5000) and q.nbytes == 0
    with pytest.raises(queue.Empty):
        q.get(timeout=0.05)
