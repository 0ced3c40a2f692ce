"""The robot's side: read a source, send its frames to a server, take the poses it sends back.

Frames go through a ``Sender``, which decides what happens when the server is slow or away:

- **live** (the default): a frame is sent as soon as fewer than ``window`` frames await their pose. When the server
  is there but slow, the newest frame waiting replaces the one before it (the latest frame wins; the one replaced
  is counted dropped). When the server is away (its liveliness token is gone), frames are kept up to
  ``buffer_s`` seconds of recording time, then the oldest are dropped, counted; they are sent when it is back.
- **reliable**: no frame is dropped: reading the source waits while ``window`` frames await their pose, and frames
  the server has not answered when it comes back are sent again (the server answers a frame it has seen already
  with the pose it gave it).
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.types import RGBDFrame, UnreadableFrame
from .transport import SERVER_KEY, key, zenoh_module
from .wire import ColorFormat, DepthFormat, WireError, camera_id, camera_message, encode_frame, read_json

__all__ = ["Sender", "StreamOptions", "StreamReport", "Streamer"]


@dataclass(frozen=True)
class StreamOptions:
    robot: str
    color: ColorFormat = "zstd"
    depth: DepthFormat = "zstd"
    jpeg_quality: int = 90
    reliable: bool = False
    rate: float = 1.0  # 1: the recording's rate; 0: as fast as the server takes them
    window: int = 4
    buffer_s: float = 2.0
    final_timeout_s: float = 120.0


@dataclass
class _Item:
    seq: int
    payload: bytes
    captured: float  # wall clock when read
    stamp: float  # the frame's own timestamp
    tries: int = 0


@dataclass
class StreamReport:
    """What a stream did, counted by the robot."""

    sent: int = 0
    resent: int = 0
    answered: int = 0
    tracked: int = 0
    lost: int = 0
    unreadable: int = 0
    dropped_latest: int = 0  # replaced by a newer frame while the server was slow (live)
    dropped_buffer: int = 0  # the oldest, while the server was away longer than the buffer (live)
    skipped: int = 0  # answered "skipped": the server, behind, tracked a newer frame (live)
    unanswered: int = 0
    server_gaps: int = 0
    bytes_sent: int = 0
    latency_ms: list[float] = field(default_factory=list)
    final: dict[str, Any] | None = None

    @property
    def dropped(self) -> int:
        return self.dropped_latest + self.dropped_buffer

    def latency(self, q: float) -> float | None:
        return float(np.percentile(self.latency_ms, q)) if self.latency_ms else None

    def as_dict(self) -> dict[str, Any]:
        p50, p95 = self.latency(50), self.latency(95)
        return {"sent": self.sent, "resent": self.resent, "answered": self.answered, "tracked": self.tracked,
                "lost": self.lost, "unreadable": self.unreadable, "dropped_latest": self.dropped_latest,
                "dropped_buffer": self.dropped_buffer, "dropped": self.dropped, "skipped": self.skipped,
                "unanswered": self.unanswered,
                "server_gaps": self.server_gaps, "bytes_sent": self.bytes_sent, "latency_p50_ms": p50,
                "latency_p95_ms": p95, "final": self.final}


class Sender:
    """The frames between the robot's reader and the network (see the module's docstring), sent by a thread of
    its own through ``put``."""

    def __init__(self, put: Callable[[bytes], None], reliable: bool, window: int, buffer_s: float,
                 report: StreamReport) -> None:
        self._put, self.reliable, self.window, self.buffer_s, self.report = put, reliable, window, buffer_s, report
        self._cond = threading.Condition()
        self._backlog: deque[_Item] = deque()
        self._latest: _Item | None = None
        self._inflight: OrderedDict[int, _Item] = OrderedDict()
        self._alive = False
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="slamkit-sender", daemon=True)
        self._thread.start()

    @property
    def server_alive(self) -> bool:
        return self._alive

    def submit(self, item: _Item) -> None:
        with self._cond:
            if self.reliable:
                while self._waiting() >= self.window and not self._closed:
                    self._cond.wait(0.1)
                self._backlog.append(item)
            elif not self._alive:
                self._backlog.append(item)
                while self._backlog and item.stamp - self._backlog[0].stamp > self.buffer_s:
                    self._backlog.popleft()
                    self.report.dropped_buffer += 1
            elif self._waiting() < self.window:
                self._backlog.append(item)
            else:
                if self._latest is not None:
                    self.report.dropped_latest += 1
                self._latest = item
            self._cond.notify_all()

    def _waiting(self) -> int:
        return len(self._backlog) + len(self._inflight) + (self._latest is not None)

    def server_changed(self, alive: bool) -> None:
        """The server's liveliness: when it comes back, the frames it did not answer are sent again."""
        with self._cond:
            if alive and not self._alive and self._inflight:
                self._backlog.extendleft(reversed(list(self._inflight.values())))
                self.report.resent += len(self._inflight)
                self._inflight.clear()
            if not alive and self._alive:
                self.report.server_gaps += 1
                if self._latest is not None:
                    self._backlog.append(self._latest)
                    self._latest = None
            self._alive = alive
            self._cond.notify_all()

    def answered(self, seq: int) -> _Item | None:
        """A pose came back for ``seq``: it and any earlier frame still awaiting one leave the window (the earlier
        ones the server dropped); the frame's item, None when it was answered already."""
        with self._cond:
            item = self._inflight.pop(seq, None)
            for s in [s for s in self._inflight if s < seq]:
                del self._inflight[s]
                self.report.unanswered += 1
            self._cond.notify_all()
            return item

    def drain(self, timeout_s: float) -> bool:
        """Wait until every frame is answered (reliable) or sent and answered within ``timeout_s``; True when none
        is left."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._waiting() and time.monotonic() < deadline:
                self._cond.wait(0.1)
            left = self._waiting()
            self.report.unanswered += left
            return left == 0

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=5)

    def _next(self) -> _Item | None:
        with self._cond:
            while not self._closed:
                if self._alive and len(self._inflight) < self.window and (self._backlog or self._latest):
                    item = self._backlog.popleft() if self._backlog else self._latest
                    if item is self._latest:
                        self._latest = None
                    assert item is not None
                    self._inflight[item.seq] = item
                    return item
                self._cond.wait(0.1)
            return None

    def _loop(self) -> None:
        while (item := self._next()) is not None:
            self._put(item.payload)
            self.report.sent += item.tries == 0  # frames, not messages: a frame sent again is counted in resent
            item.tries += 1
            self.report.bytes_sent += len(item.payload)


class Streamer:
    """Streams frames over an open Zenoh ``session`` to a ``slamkit serve``; ``log`` gets its status lines."""

    def __init__(self, session: Any, options: StreamOptions, source_text: str,
                 log: Callable[[str], None] = lambda line: None, status_every_s: float = 2.0,
                 guessed: str | None = None) -> None:
        self.z, self.options, self.source_text, self.log = session, options, source_text, log
        #: where the source guessed its camera from (None: it knows it), told to the server with the camera
        self.guessed = guessed
        self.stream = uuid.uuid4().hex[:16]
        self.report = StreamReport()
        self._final = threading.Event()
        self._camera: bytes | None = None
        self._status_every, self._last_status = status_every_s, time.monotonic()
        self._last_reply: dict[str, Any] = {}
        self._servers: set[str] = set()
        robot = options.robot
        zenoh = zenoh_module()
        self._pub = session.declare_publisher(key(robot, "frame"), reliability=zenoh.Reliability.RELIABLE,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        self.sender = Sender(self._pub.put, options.reliable, options.window, options.buffer_s, self.report)
        self._token = session.liveliness().declare_token(key(robot, "alive"))
        self._replies = session.declare_subscriber(key(robot, "pose"), self._on_reply)
        self._camera_q = session.declare_queryable(key(robot, "camera"), self._on_camera_query)
        # last: its callback runs at once for a server already there
        self._server = session.liveliness().declare_subscriber(f"{SERVER_KEY}/*", self._on_server, history=True)

    def _on_server(self, sample: Any) -> None:
        name = str(sample.key_expr)
        if str(sample.kind).endswith("PUT"):
            self._servers.add(name)
        else:
            self._servers.discard(name)
        alive = bool(self._servers)
        if alive != self.sender.server_alive:
            self.log(f"{self.options.robot}: {'server is there' if alive else 'server gone: buffering frames'}")
            if alive and self._camera is not None:
                self.z.put(key(self.options.robot, "camera"), self._camera)
        self.sender.server_changed(alive)

    def _on_camera_query(self, query: Any) -> None:
        if self._camera is not None:
            query.reply(key(self.options.robot, "camera"), self._camera)

    def _on_reply(self, sample: Any) -> None:
        try:
            data = read_json(sample.payload.to_bytes(), "pose reply")
        except WireError:
            return
        if data.get("stream") != self.stream:
            return
        if data.get("final"):
            self.report.final = data
            self._final.set()
            return
        seq = data.get("seq")
        if type(seq) is not int:  # (a forged or damaged reply: a string, a float, true, a list)
            return
        item = self.sender.answered(seq)
        if item is None:
            return
        self.report.answered += 1
        status = data.get("status")
        if status == "skipped":  # the server was behind and tracked a newer frame instead: no pose, no latency
            self.report.skipped += 1
            return
        self.report.latency_ms.append((time.time() - item.captured) * 1e3)
        if status == "ok":
            self.report.tracked += 1
        else:
            self.report.lost += 1
        self._last_reply = data

    def _send_camera(self, frame: RGBDFrame) -> None:
        msg = camera_message(self.stream, frame.camera, self.source_text, self.guessed)
        if msg != self._camera:
            self._camera = msg
            self.z.put(key(self.options.robot, "camera"), msg)

    def run(self, frames: Iterable[RGBDFrame | UnreadableFrame], live_source: bool) -> StreamReport:
        """Send every frame (paced unless ``live_source`` or ``rate`` 0), then wait for the poses and the server's
        summary of the run."""
        o = self.options
        t0_wall = t0_stamp = None
        cam_id = ""
        seq = -1
        try:
            for frame in frames:
                if isinstance(frame, UnreadableFrame):
                    self.report.unreadable += 1
                    continue
                seq += 1
                if o.rate > 0 and not live_source:
                    if t0_wall is None:
                        t0_wall, t0_stamp = time.monotonic(), frame.timestamp
                    assert t0_stamp is not None
                    time.sleep(max(0.0, t0_wall + (frame.timestamp - t0_stamp) / o.rate - time.monotonic()))
                captured = time.time()
                if camera_id(frame.camera) != cam_id:  # a source may change its camera (a new calibration)
                    self._send_camera(frame)
                    cam_id = camera_id(frame.camera)
                payload = encode_frame(frame, self.stream, seq, captured, o.color, o.depth, o.jpeg_quality, keep=o.reliable)
                self.sender.submit(_Item(seq, payload, captured, frame.timestamp))
                self._status()
        finally:
            self.sender.drain(o.final_timeout_s if o.reliable else 5.0)
            # the last frame's number: the end may overtake frames still on their way (another key expression)
            self.z.put(key(o.robot, "end"), json.dumps({"stream": self.stream, "last": seq}).encode())
            if not self._final.wait(o.final_timeout_s if self.sender.server_alive else 0.5):
                self.log(f"{o.robot}: the server did not confirm the end of the run")
            self.sender.close()
        return self.report

    def _status(self) -> None:
        now = time.monotonic()
        if now - self._last_status < self._status_every:
            return
        self._last_status = now
        r, last = self.report, self._last_reply
        p50 = r.latency(50)
        state = last.get("status", "-") if self.sender.server_alive else "server away"
        self.log(f"{self.options.robot}: {r.sent} sent, {r.answered} poses back, tracking {state}, lost {r.lost}, "
                 f"dropped {r.dropped}, skipped by the server {r.skipped}"
                 + (f", latency p50 {p50:.0f} ms" if p50 is not None else ""))

    def close(self) -> None:
        for entity in (self._camera_q, self._replies, self._server, self._token, self._pub):
            entity.undeclare()
