"""slamkit stream / slamkit serve over Zenoh, on loopback: the wire format, the robot's sender, and real servers
and robots in subprocesses (issue 22)."""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import slamkit
from slamkit.core.errors import ConfigError
from slamkit.network.robot import Sender, StreamReport, _Item
from slamkit.network.wire import WireError, check_robot_name, decode_frame, encode_frame, read_header

pytest.importorskip("zenoh")

SLAMKIT = [sys.executable, "-m", "slamkit.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sample_frames(n: int = 3) -> list[slamkit.RGBDFrame]:
    return list(slamkit.Session.open(slamkit.open_recording()).frames(limit=n, depth_model=False))


# -- the wire format --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("color", "depth"), [("zstd", "zstd"), ("png", "png"), ("png", "zstd"), ("jpeg", "png")])
def test_a_frame_round_trips(color: str, depth: str) -> None:
    frame = sample_frames(1)[0]
    payload = encode_frame(frame, "s1", 7, 123.5, color, depth)  # type: ignore[arg-type]
    header = read_header(payload)
    assert (header.seq, header.index, header.stream, header.captured) == (7, frame.index, "s1", 123.5)
    back = decode_frame(payload, header, frame.camera)
    assert back.timestamp == frame.timestamp and back.stamps == frame.stamps
    assert np.array_equal(back.depth_m, frame.depth_m)  # depth is lossless in both encodings
    assert back.color.flags.writeable  # an array like any decoder's, whatever the encoding
    if color != "jpeg":
        assert np.array_equal(back.color, frame.color)
    else:
        rmse = np.sqrt(np.mean((back.color.astype(float) - frame.color.astype(float)) ** 2))
        assert 20 * np.log10(255 / rmse) > 30  # dB: JPEG at quality 90 on a noisy image


@pytest.mark.parametrize("encoding", ["zstd", "png"])
def test_a_damaged_or_foreign_message_is_a_wire_error(encoding: str) -> None:
    frame = sample_frames(1)[0]
    payload = encode_frame(frame, "s1", 0, 0.0, encoding, encoding)  # type: ignore[arg-type]
    for bad in (b"", b"hello", payload[:6], payload[:40], payload[:-1], payload + b"x",
                payload[:8] + b"[" + payload[9:]):
        with pytest.raises(WireError):
            read_header(bad)
    header = read_header(payload)
    colour_at = len(payload) - header.depth_bytes - header.color_bytes
    for at in (colour_at + header.color_bytes // 2, len(payload) - header.depth_bytes // 2):  # inside each image
        flipped = bytearray(payload)
        flipped[at] ^= 0xFF
        with pytest.raises(WireError):
            decode_frame(bytes(flipped), header, frame.camera)


def _forged(payload: bytes, color: bytes | None = None, depth: bytes | None = None, **fields: object) -> bytes:
    """``payload`` with its colour or depth bytes replaced and header fields changed (the byte counts follow)."""
    import struct

    n = struct.unpack(">I", payload[4:8])[0]
    header = json.loads(payload[8:8 + n])
    body = payload[8 + n:]
    c, d = body[:header["nc"]], body[header["nc"]:]
    c, d = color if color is not None else c, depth if depth is not None else d
    header.update(nc=len(c), nd=len(d), **fields)
    text = json.dumps(header).encode()
    return b"SKF1" + struct.pack(">I", len(text)) + text + c + d


def test_bombs_and_impossible_stamps_are_refused_before_they_reach_memory() -> None:
    import cv2
    import zstandard

    frame = sample_frames(1)[0]
    payload = encode_frame(frame, "s1", 0, 0.0, "png", "zstd")
    header = read_header(payload)
    cam = frame.camera
    # a zstd frame that declares ten times the image's bytes (a real bomb declares gigabytes), as depth or colour
    big = zstandard.ZstdCompressor(write_content_size=True).compress(bytes(30 * cam.width * cam.height))
    zstd_colour = encode_frame(frame, "s1", 0, 0.0, "zstd", "zstd")
    for bomb in (_forged(payload, depth=big), _forged(zstd_colour, color=big)):
        with pytest.raises(WireError, match="declares"):
            decode_frame(bomb, read_header(bomb), cam)
    # a BMP sent as colour PNG: OpenCV would decode it whatever size it claims
    bmp = cv2.imencode(".bmp", frame.color)[1].tobytes()
    with pytest.raises(WireError, match="not a PNG or JPEG"):
        forged = _forged(payload, color=bmp)
        decode_frame(forged, read_header(forged), cam)
    for stamp in (float("nan"), float("inf")):
        with pytest.raises(WireError, match="not a finite number"):
            read_header(_forged(payload, t=stamp))
    assert decode_frame(payload, header, cam).index == frame.index  # the honest message still decodes


@pytest.mark.parametrize("name", ["../x", "a/b", "", "-r", "_server", "r*", "x" * 65, "r 1", "r1.2"])
def test_robot_names_cannot_leave_the_output_folder(name: str) -> None:
    with pytest.raises(ConfigError):
        check_robot_name(name)
    assert check_robot_name("robot_7-a") == "robot_7-a"


# -- the robot's sender, without a network ---------------------------------------------------------------------


def _sender(reliable: bool, window: int = 2, buffer_s: float = 0.25) -> tuple[Sender, list[bytes], StreamReport]:
    sent: list[bytes] = []
    report = StreamReport()
    return Sender(sent.append, reliable, window, buffer_s, report), sent, report


def _item(seq: int) -> _Item:
    return _Item(seq, str(seq).encode(), time.time(), seq / 30)


def _settle(sent: list[bytes], n: int) -> None:
    deadline = time.monotonic() + 5
    while len(sent) < n and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)


def test_live_the_latest_frame_wins_while_the_server_is_slow() -> None:
    sender, sent, report = _sender(reliable=False)
    sender.server_changed(True)
    for seq in range(6):  # the server answers none: two in flight, then each new frame replaces the one waiting
        sender.submit(_item(seq))
    _settle(sent, 2)
    assert sent == [b"0", b"1"] and report.dropped_latest == 3
    sender.answered(1)  # 0 and 1 answered (0 counted unanswered): the latest waiting frame goes
    _settle(sent, 3)
    assert sent[-1] == b"5" and report.unanswered == 1
    sender.close()


def test_live_frames_wait_for_an_absent_server_up_to_the_buffer_then_the_oldest_go() -> None:
    sender, sent, report = _sender(reliable=False, window=4, buffer_s=0.25)
    for seq in range(12):  # 0.4 s of frames at 30/s while no server is there: the 0.25 s newest are kept
        sender.submit(_item(seq))
    assert sent == [] and report.dropped_buffer == 4
    sender.server_changed(True)
    _settle(sent, 4)
    assert sent == [b"4", b"5", b"6", b"7"]
    sender.close()


def test_reliable_frames_unanswered_when_the_server_went_are_sent_again() -> None:
    sender, sent, report = _sender(reliable=True, window=3)
    sender.server_changed(True)
    for seq in range(3):
        sender.submit(_item(seq))
    _settle(sent, 3)
    sender.answered(0)
    sender.server_changed(False)
    sender.server_changed(True)  # a restarted server: 1 and 2 again, in order
    _settle(sent, 5)
    assert sent == [b"0", b"1", b"2", b"1", b"2"] and report.resent == 2 and report.server_gaps == 1
    assert report.dropped == 0
    sender.close()


# -- servers and robots in subprocesses --------------------------------------------------------------------------


def _serve(port: int, out: Path, *extra: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([*SLAMKIT, "serve", "--listen", f"tcp/127.0.0.1:{port}", "-o", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    said = [proc.stdout.readline()]
    while "--map" in extra and len(said) < 4 and "listening" not in said[-1]:  # (a map is said first)
        said.append(proc.stdout.readline())
    if "listening" not in said[-1]:
        proc.kill()  # (not left behind by a failing test)
        proc.communicate(timeout=30)
        raise AssertionError(f"the server did not start: {said}")
    return proc


def _stop(proc: subprocess.Popen[str]) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    return out


def _stream(port: int, robot: str, *extra: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*SLAMKIT, "stream", "--to", f"tcp/127.0.0.1:{port}", "--robot", robot, "-q", *extra],
                          capture_output=True, text=True, timeout=timeout, env={**os.environ, "SLAMKIT_PASSWORD": ""})


@pytest.mark.slow
def test_two_reliable_robots_get_the_offline_run(tmp_path: Path) -> None:
    port = free_port()
    views = ["--view", "rerun", "--save", str(tmp_path / "views")] if importlib.util.find_spec("rerun") else []
    server = _serve(port, tmp_path / "srv", *views)
    try:
        robots = [subprocess.Popen([*SLAMKIT, "stream", "--to", f"tcp/127.0.0.1:{port}", "--robot", name, "--reliable",
                                    "--rate", "0", "-q"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                  for name in ("r1", "r2")]
        outputs = [p.communicate(timeout=180)[0] for p in robots]
        assert [p.returncode for p in robots] == [0, 0], outputs
    finally:
        log = _stop(server)
    offline = slamkit.run(output=tmp_path / "offline")
    expected = (tmp_path / "offline" / "trajectory.txt").read_text()
    for name in ("r1", "r2"):
        assert (tmp_path / "srv" / name / "trajectory.txt").read_text() == expected, log
        stats = json.loads((tmp_path / "srv" / name / "stats.json").read_text())
        assert stats["stream"]["robot"] == name and stats["frames"] == offline.frames
        assert stats["stream"]["gap_frames"] == 0 and "sent by robot" in stats["camera"]["origin"]
    assert "20 poses back (20 tracked" in outputs[0]
    if views:  # each robot's run watched: a recording per robot
        assert (tmp_path / "views" / "r1.rrd").stat().st_size > 0 and (tmp_path / "views" / "r2.rrd").stat().st_size > 0


@pytest.mark.slow
def test_a_map_served_to_one_robot_then_localized_in_by_another(tmp_path: Path) -> None:
    port = free_port()
    path = tmp_path / "desk.map"
    server = _serve(port, tmp_path / "a", "--map", str(path))
    try:
        r1 = _stream(port, "r1", "--reliable", "--rate", "0")
        assert r1.returncode == 0, r1.stdout + r1.stderr
    finally:
        log = _stop(server)
    assert f"-> {path}" in log, log
    made = slamkit.Map.open(path).info()
    assert len(made.sessions) == 1 and made.keyframes > 1 and (tmp_path / "a" / "map" / "map.ply").exists()
    before = path.read_bytes()
    server = _serve(port, tmp_path / "b", "--map", str(path), "--localize")
    try:
        r2 = _stream(port, "r2", "--reliable", "--rate", "0")
        assert r2.returncode == 0, r2.stdout + r2.stderr
    finally:
        log = _stop(server)
    assert path.read_bytes() == before, log  # read only
    stats = json.loads((tmp_path / "b" / "r2" / "stats.json").read_text())
    assert stats["map"]["saved_keyframes"] == made.keyframes and stats["map"]["localize"]
    assert stats["map"]["localized"] == stats["frames"] == 20 and stats["map"]["new_keyframes"] == 0


@pytest.mark.slow
def test_a_server_killed_and_restarted_mid_stream(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "srv"
    server = _serve(port, out)
    robot = subprocess.Popen([*SLAMKIT, "stream", "--to", f"tcp/127.0.0.1:{port}", "--robot", "r1", "--buffer", "0.3",
                              "--report", str(tmp_path / "report.json"), "--set", "source.type=synthetic",
                              "--set", "source.n_frames=120", "--set", "source.width=160", "--set", "source.height=120"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(3.0)  # the robot streams at 30 frames/s
    server.kill()
    server.wait()
    time.sleep(1.5)  # away longer than the robot's buffer
    server = _serve(port, out)
    try:
        text = robot.communicate(timeout=120)[0]
    finally:
        log = _stop(server)
    assert robot.returncode == 0, text + log
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["server_gaps"] == 1 and report["dropped_buffer"] > 0, report
    assert report["sent"] + report["dropped"] == 120, report
    assert "while the server was away" in text and f"{report['dropped_buffer']} while the server was away" in text
    # the first server's run keeps what it wrote; the run after the restart is the next folder
    assert (out / "r1" / "trajectory_odometry.txt").stat().st_size > 0
    resumed = json.loads((out / "r1.2" / "stats.json").read_text())
    assert resumed["frames"] == report["final"]["frames"] > 0 and resumed["stream"]["robot"] == "r1"


@pytest.mark.slow
def test_bad_names_and_wrong_credentials_are_refused(tmp_path: Path) -> None:
    port = free_port()
    users = tmp_path / "users.txt"
    users.write_text("r1:right-one\n")
    (tmp_path / "pw").write_text("right-one\n")
    (tmp_path / "bad").write_text("wrong\n")
    server = _serve(port, tmp_path / "srv", "--users", str(users))
    try:
        named = _stream(port, "../x")
        assert named.returncode == 2 and "robot name '../x'" in named.stderr and "Traceback" not in named.stderr
        wrong = _stream(port, "r1", "--user", "r1", "--password-file", str(tmp_path / "bad"), "--timeout", "2")
        assert wrong.returncode == 2 and "refused this robot's user/password" in wrong.stderr, wrong.stderr
        assert "Traceback" not in wrong.stderr and len(wrong.stderr.strip().splitlines()) == 1
        nobody = _stream(port, "r1", "--timeout", "2")
        assert nobody.returncode == 2
        right = _stream(port, "r1", "--user", "r1", "--password-file", str(tmp_path / "pw"), "--reliable", "--rate", "0",
                        "--set", "pipeline.max_frames=4")
        assert right.returncode == 0, right.stdout + right.stderr
    finally:
        _stop(server)
    assert json.loads((tmp_path / "srv" / "r1" / "stats.json").read_text())["frames"] == 4
    assert not (tmp_path / "x").exists()


def test_a_malformed_message_is_skipped_and_a_robot_that_comes_back_continues(tmp_path: Path) -> None:
    """In process: a server, and a Zenoh client that plays a robot by hand."""
    import zenoh

    from slamkit.network.server import Server
    from slamkit.network.transport import key, open_zenoh
    from slamkit.network.wire import camera_message

    port = free_port()
    lines: list[str] = []
    z_server = open_zenoh("peer", listen=[f"tcp/127.0.0.1:{port}"])
    server = Server(z_server, slamkit.Session.open(None).config, tmp_path / "srv", log=lines.append)
    z = open_zenoh("client", connect=[f"tcp/127.0.0.1:{port}"])
    frames = sample_frames(6)
    camera = camera_message("s", frames[0].camera, "test")
    queryable = z.declare_queryable(key("r9", "camera"), lambda q: q.reply(key("r9", "camera"), camera))

    def put(k: str, payload: bytes) -> None:  # blocking, as the robot's sender puts: none lost to a full queue
        z.put(k, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def wait_for(what: str) -> None:
        deadline = time.monotonic() + 10
        while what not in "\n".join(lines) and time.monotonic() < deadline:
            time.sleep(0.05)

    try:
        time.sleep(0.5)  # the server's subscriptions reach the client
        put(key("r9", "frame"), b"not a frame")
        payload = encode_frame(frames[0], "s", 0, time.time())
        put(key("r9", "frame"), payload[: len(payload) // 2])
        put("slamkit/r.9/frame", payload)
        token = z.liveliness().declare_token(key("r9", "alive"))
        for seq in (0, 1, 2, 2):  # 2 twice: sent again, answered as before
            put(key("r9", "frame"), encode_frame(frames[seq], "s", seq, time.time(), keep=True))
        time.sleep(1.5)
        token.undeclare()  # the robot goes away and comes back; frames 3 and 4 never arrived
        wait_for("r9: disconnected")
        token = z.liveliness().declare_token(key("r9", "alive"))
        wait_for("r9: back")
        put(key("r9", "frame"), encode_frame(frames[5], "s", 5, time.time(), keep=True))
        put(key("r9", "end"), b'{"stream": "s", "last": 5}')  # as a robot ends: its last frame may come after
        wait_for("r9: run finished")
    finally:
        queryable.undeclare()
        server.close()
        z.close()
        z_server.close()
    said = "\n".join(lines)
    assert said.count("r9: frame message skipped") == 2 and "refused: robot name 'r.9'" in said, said
    stats = json.loads((tmp_path / "srv" / "r9" / "stats.json").read_text())
    s = stats["stream"]
    assert stats["frames"] == 4 and s["gap_frames"] == 2 and s["duplicates"] == 1 and s["disconnects"] == 1, s
    assert not (tmp_path / "srv" / "r.9").exists()


@pytest.mark.slow
def test_with_users_no_robot_can_stream_as_another_or_read_it(tmp_path: Path) -> None:
    """User evil, authenticated, goes after r1 while r1 streams: frames, a camera and a stream end as r1, forged pose
    replies to r1, and subscriptions to every key. The server's access control lets none of it through."""
    import zenoh

    from slamkit.network.transport import Credentials, key, open_zenoh

    port = free_port()
    (tmp_path / "users.txt").write_text("r1:pw-r1\nevil:pw-evil\n")
    (tmp_path / "pw").write_text("pw-r1\n")
    server = _serve(port, tmp_path / "srv", "--users", str(tmp_path / "users.txt"))
    evil = open_zenoh("client", connect=[f"tcp/127.0.0.1:{port}"], credentials=Credentials("evil", "pw-evil"))
    sent: set[bytes] = set()
    seen: list[bytes] = []
    subs = [evil.declare_subscriber(k, lambda s: seen.append(s.payload.to_bytes()))
            for k in ("slamkit/**", key("r1", "frame"), key("r1", "pose"), key("r1", "camera"))]
    frame = sample_frames(1)[0]
    try:
        robot = subprocess.Popen([*SLAMKIT, "stream", "--to", f"tcp/127.0.0.1:{port}", "--robot", "r1", "--user", "r1",
                                  "--password-file", str(tmp_path / "pw"), "--reliable", "--rate", "0", "-q"],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        n = 0
        while robot.poll() is None and n < 400:
            n += 1
            forged = [(key("r1", "frame"), encode_frame(frame, "s1", 10**6 + n, time.time(), keep=True)),
                      (key("r1", "pose"), json.dumps({"stream": "s1", "seq": n, "status": "ok", "final": n % 7 == 0})
                       .encode()),
                      (key("r1", "end"), json.dumps({"stream": "s1", "last": n}).encode()),
                      (key("r1", "camera"), b'{"forged": true}')]
            for k, payload in forged:
                sent.add(payload)
                evil.put(k, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            replies = list(evil.get(key("r1", "camera"), timeout=0.2))
            seen += [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        out = robot.communicate(timeout=120)[0]
    finally:
        for sub in subs:
            sub.undeclare()
        evil.close()
        log = _stop(server)
    assert robot.returncode == 0 and n > 5, out + log
    assert "20 poses back (20 tracked" in out, out
    assert set(seen) <= sent, "evil received what was not its own"  # (a session sees its own puts)
    runs = sorted(p.name for p in (tmp_path / "srv").iterdir() if p.is_dir())
    assert runs == ["r1"], runs  # no run split off by forged frames, no evil run
    stats = json.loads((tmp_path / "srv" / "r1" / "stats.json").read_text())
    assert stats["frames"] == 20 and stats["stream"]["duplicates"] == 0 and stats["stream"]["gap_frames"] == 0


def test_the_server_takes_no_message_over_its_size_limit() -> None:
    """Zenoh's own limit on the server: a message over it is dropped before it is assembled in memory, and the
    robot's link stays up for the next."""
    from slamkit.network.transport import open_zenoh

    port = free_port()
    server = open_zenoh("peer", listen=[f"tcp/127.0.0.1:{port}"], max_message_bytes=2**20)
    sizes: list[int] = []
    sub = server.declare_subscriber("slamkit/*/frame", lambda s: sizes.append(len(s.payload.to_bytes())))
    robot = open_zenoh("client", connect=[f"tcp/127.0.0.1:{port}"])
    try:
        time.sleep(0.5)  # (the subscription reaches the client)
        for n in (1000, 3 * 2**20, 2000):
            robot.put("slamkit/r1/frame", b"x" * n)
        deadline = time.monotonic() + 10
        while len(sizes) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
        robot.close()
        server.close()
    assert sizes == [1000, 2000]


def test_an_open_server_needs_users_or_insecure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from slamkit.cli import main
    from slamkit.cli.serve import _loopback
    from slamkit.network.transport import Credentials

    assert main(["serve", "--listen", "tcp/0.0.0.0:7447", "-o", str(tmp_path / "srv")]) == 2
    err = capsys.readouterr().err
    assert "without --users" in err and "--insecure" in err and not (tmp_path / "srv").exists()
    (tmp_path / "open.json5").write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7448"] } }')
    assert main(["serve", "--zenoh-config", str(tmp_path / "open.json5"), "-o", str(tmp_path / "srv")]) == 2
    assert "listening on tcp/0.0.0.0:7448" in capsys.readouterr().err  # (the file's endpoints are checked too)
    assert [_loopback(e) for e in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447", "udp/127.0.0.9:1",
                                   "tcp/0.0.0.0:7447", "tcp/192.168.1.5:7447", "tls/[::]:7447")] == [True] * 4 + [False] * 3
    (tmp_path / "users.txt").write_text("r1:a\nbad/name:b\n")
    with pytest.raises(ConfigError, match="line 2: user 'bad/name' cannot name a robot"):
        Credentials.for_server(str(tmp_path / "users.txt"))
    assert main(["stream", "--to", "tcp/127.0.0.1:1", "--robot", "r2", "--user", "r1"]) == 2
    assert "stream only as robot r1" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make certificates")
def test_tls_from_a_zenoh_config_file(tmp_path: Path) -> None:
    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "1",
            "-subj", "/CN=slamkit test CA")
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "key.pem", "-out", "server.csr", "-subj", "/CN=localhost")
    (tmp_path / "ext").write_text("subjectAltName=DNS:localhost\n")
    openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial",
            "-out", "server.pem", "-days", "1", "-extfile", "ext")
    port = free_port()
    (tmp_path / "server.json5").write_text(
        f'{{listen: {{endpoints: ["tls/127.0.0.1:{port}"]}}, transport: {{link: {{tls: {{'
        f'listen_certificate: "{tmp_path}/server.pem", listen_private_key: "{tmp_path}/key.pem"}}}}}}}}')
    (tmp_path / "robot.json5").write_text(f'{{transport: {{link: {{tls: {{root_ca_certificate: "{tmp_path}/ca.pem"}}}}}}}}')
    server = subprocess.Popen([*SLAMKIT, "serve", "--zenoh-config", str(tmp_path / "server.json5"), "-o",
                               str(tmp_path / "srv")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert server.stdout is not None and "server.json5" in server.stdout.readline()
    try:
        plain = subprocess.run([*SLAMKIT, "stream", "--to", f"tcp/127.0.0.1:{port}", "--robot", "r1", "--timeout", "2"],
                               capture_output=True, text=True, timeout=60)
        assert plain.returncode == 2  # the port speaks TLS only
        tls = subprocess.run([*SLAMKIT, "stream", "--to", f"tls/localhost:{port}", "--zenoh-config",
                              str(tmp_path / "robot.json5"), "--robot", "r1", "--reliable", "--rate", "0", "-q",
                              "--set", "pipeline.max_frames=3"], capture_output=True, text=True, timeout=60)
        assert tls.returncode == 0, tls.stdout + tls.stderr
    finally:
        _stop(server)
    assert json.loads((tmp_path / "srv" / "r1" / "stats.json").read_text())["frames"] == 3


# -- fuzzing the wire format ------------------------------------------------------------------------------------
@functools.cache
def _fuzz_frame() -> tuple[bytes, Any]:
    """A small frame message (the sample's first frame at a quarter size, zstd depth) and its camera."""
    from slamkit.network.wire import encode_frame

    frame = next(iter(slamkit.Session.open(slamkit.open_recording()).frames(limit=1, depth_model=False)))
    small = frame.camera.scaled(0.25)
    import cv2

    color = cv2.resize(frame.color, (small.width, small.height), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(frame.depth_m, (small.width, small.height), interpolation=cv2.INTER_NEAREST)
    from dataclasses import replace

    tiny = replace(frame, color=color, depth_m=depth, camera=small)
    depth_format = "zstd" if importlib.util.find_spec("zstandard") else "png"
    return encode_frame(tiny, "s1", 0, 1.0, depth_format, depth_format), small  # type: ignore[arg-type]


def _read_or_refuse(payload: bytes, camera: Any) -> None:
    """A frame message is read whole, or refused with a WireError: never another exception."""
    from slamkit.network.wire import WireError, decode_frame, read_camera, read_header

    try:
        decode_frame(payload, read_header(payload), camera)
    except WireError:
        pass
    try:
        read_camera(payload)
    except WireError:
        pass


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400))
def test_random_bytes_are_refused_as_messages(data: bytes) -> None:
    from slamkit.network.wire import MAGIC

    _, camera = _fuzz_frame()
    _read_or_refuse(data, camera)
    _read_or_refuse(MAGIC + data, camera)  # past the magic, into the header's length and JSON


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8), st.integers(0, 10**6))
def test_a_damaged_frame_is_read_or_refused(flips: list[tuple[int, int]], cut: int) -> None:
    payload, camera = _fuzz_frame()
    damaged = bytearray(payload)
    for at, value in flips:
        damaged[at % len(damaged)] = value
    _read_or_refuse(bytes(damaged), camera)
    _read_or_refuse(bytes(damaged[: cut % len(damaged)]), camera)


HOSTILE = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(), st.text(max_size=8),
                    st.lists(st.integers(), max_size=3), st.sampled_from([float("inf"), float("nan"), -1, 0, 10**12]))
FIELDS = ["stream", "seq", "index", "t", "tc", "td", "camera", "color", "depth", "w", "h", "nc", "nd", "captured", "keep"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(FIELDS), HOSTILE, min_size=1, max_size=3))
def test_any_header_fields_are_read_or_refused(fields: dict[str, Any]) -> None:
    import json as _json
    import struct

    from slamkit.network.wire import MAGIC

    payload, camera = _fuzz_frame()
    n = struct.unpack(">I", payload[4:8])[0] if payload[:4] == MAGIC[:4] else 0
    header = _json.loads(payload[len(MAGIC) + 4:len(MAGIC) + 4 + n]) if n else {}
    body = payload[len(MAGIC) + 4 + n:]
    forged = _json.dumps({**header, **fields}).encode()
    _read_or_refuse(MAGIC + struct.pack(">I", len(forged)) + forged + body, camera)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(["width", "height", "fx", "fy", "cx", "cy", "distortion", "depth_scale",
                                        "depth_readout_s", "disparity_gradient", "depth_noise"]), HOSTILE, max_size=3))
def test_any_camera_message_is_read_or_refused(fields: dict[str, Any]) -> None:
    from slamkit.network.wire import camera_message

    _, camera = _fuzz_frame()
    message = json.loads(camera_message("s1", camera, "test"))
    message["camera"].update(fields)
    _read_or_refuse(json.dumps(message).encode(), camera)
