"""The server's side: one run per robot, fed by the frames it streams, each pose sent back to it.

Every robot has its own worker thread and queue, so a slow robot does not hold up another, and the Zenoh
callbacks only queue bytes (decoding and tracking happen in the worker). A robot's stream is one run, written to
``OUTPUT/NAME/`` (a later stream of the same robot, after that one ended: ``OUTPUT/NAME.2/`` and so on, so nothing is
overwritten). A robot that disconnects and comes back continues its run: the frames it could not send are a gap,
counted, and tracking relocalizes. A message that cannot be read is logged with the robot's name and skipped.

With a shared map (``slamkit serve --map FILE``, ``slamkit.session.shared``) every robot's run tracks in the one map:
each relocalizes in it (the saved keyframes and the ones the other robots make), extends it (unless the map is only
read), and gets its poses back in the map's frame; the map's own outputs go to ``OUTPUT/map/`` when the server stops.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..contract.config import ResolvedConfig
from ..core.camera import CameraChoice
from ..core.errors import SlamkitError
from ..core.logs import SAID
from ..core.types import CameraModel
from ..session.run import Run
from ..session.shared import SharedMap
from .transport import PRESENCE, SERVER_KEY, SERVER_SUBSCRIBES, key
from .wire import FrameHeader, WireError, check_robot_name, decode_frame, pose_reply, read_camera, read_header, read_json

__all__ = ["RobotRun", "Server"]

logger = logging.getLogger(__name__)

#: messages, and their bytes, waiting per robot; a robot's window is far smaller, so only a flood from one fills it
QUEUE = 64
QUEUE_BYTES = 64 * 2**20
#: the largest message the server's Zenoh assembles (its own limit, applied before a message is in memory)
MAX_MESSAGE_BYTES = 48 * 2**20
#: how far a frame's sequence number may run ahead of the last one: this many frames, and as many as a robot sending
#: MAX_FPS could have numbered since (one frame numbered 10^9 would otherwise make every later one a duplicate)
MAX_SEQ_STEP = 300
MAX_FPS = 120
#: how long the end of a stream waits for the frames the robot says it sent before it
END_GRACE_S = 3.0
#: a robot without a run that sent nothing for this long gives its thread back (it gets a new one when it returns)
RETIRE_S = 30.0
#: names refused that are said one by one; after them, only a count (a peer inventing names cannot flood the log)
SAID_REFUSALS = 20


@dataclass
class _Counts:
    frames: int = 0
    tracked: int = 0
    lost: int = 0
    gap_frames: int = 0  # sequence numbers that never arrived (dropped by the robot, or lost on the way)
    duplicates: int = 0
    skipped: int = 0  # messages that could not be read
    skipped_newer: int = 0  # frames not tracked because a newer one of the stream was waiting (newest first)
    server_dropped: int = 0
    disconnects: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class RobotRun:
    """A robot's current stream and its run."""

    name: str
    stream: str
    run: Run
    folder: Path
    source: str = ""
    last_seq: int = -1
    last_at: float = 0.0  # when the last frame was taken (monotonic)
    #: the robot said its stream ended with this frame, which has not arrived yet (the end overtook it)
    end_after: int | None = None
    end_said: float = 0.0
    counts: _Counts = field(default_factory=_Counts)
    replies: OrderedDict[int, bytes] = field(default_factory=OrderedDict)


class MessageQueue:
    """A robot's messages waiting, at most ``max_items`` and ``max_bytes`` of them: a message offered past either
    drops the oldest (the newest is always kept). Offered from Zenoh's threads, taken by the robot's."""

    def __init__(self, max_items: int = QUEUE, max_bytes: int = QUEUE_BYTES) -> None:
        self.max_items, self.max_bytes = max_items, max_bytes
        self._items: deque[tuple[str, bytes]] = deque()
        self._bytes = 0
        self._cond = threading.Condition()

    def offer(self, kind: str, payload: bytes) -> int:
        """Queue a message; how many older ones it dropped."""
        with self._cond:
            self._items.append((kind, payload))
            self._bytes += len(payload)
            dropped = 0
            while len(self._items) > 1 and (len(self._items) > self.max_items or self._bytes > self.max_bytes):
                self._bytes -= len(self._items.popleft()[1])
                dropped += 1
            self._cond.notify()
            return dropped

    def get(self, timeout: float) -> tuple[str, bytes]:
        """The oldest message, waiting up to ``timeout`` s for one (queue.Empty where none came)."""
        with self._cond:
            if not self._cond.wait_for(lambda: bool(self._items), timeout):
                raise queue.Empty
            kind, payload = self._items.popleft()
            self._bytes -= len(payload)
            return kind, payload

    def waiting(self) -> list[tuple[str, bytes]]:
        with self._cond:
            return list(self._items)

    @property
    def nbytes(self) -> int:
        with self._cond:
            return self._bytes


class _Robot:
    """A robot known to the server: its queue, its worker, and its current run (None between streams)."""

    def __init__(self, server: Server, name: str) -> None:
        self.server, self.name = server, name
        self.queue = MessageQueue()
        self.current: RobotRun | None = None
        self.cameras: dict[str, CameraModel] = {}
        self.guessed: dict[str, str] = {}  # camera id -> where the robot's source guessed it from
        self.source = ""
        self.streams = 0
        self.alive = False
        self.idle_since = time.monotonic()
        self.last_message = time.monotonic()
        self.view: Any = None
        self._pub = server.z.declare_publisher(key(name, "pose"))
        self.thread = threading.Thread(target=self._loop, name=f"slamkit-robot-{name}", daemon=True)
        self.thread.start()

    def offer(self, kind: str, payload: bytes) -> None:
        """Queue a message (called from Zenoh's threads: no work here); a full queue drops its oldest ones."""
        dropped = self.queue.offer(kind, payload)
        current = self.current
        if dropped and current is not None:
            current.counts.server_dropped += dropped

    def _next(self) -> tuple[str, bytes]:
        return self.queue.get(timeout=1.0)

    def _newer_waiting(self, header: FrameHeader) -> bool:
        """Whether a newer frame of ``header``'s stream waits behind it."""
        for kind, payload in self.queue.waiting():
            if kind == "frame":
                try:
                    other = read_header(payload)
                except WireError:
                    continue  # (said when its turn comes)
                if other.stream == header.stream and other.seq > header.seq:
                    return True
        return False

    def _loop(self) -> None:
        while True:
            try:
                kind, payload = self._next()
            except queue.Empty:
                self._check_idle()
                if self.current is None and self.server.retire(self):
                    return
                continue
            self.last_message = time.monotonic()
            if kind == "stop":
                self._finish("the server stops")
                return
            try:
                {"frame": self._frame, "camera": self._camera, "end": self._end}[kind](payload)
            except SlamkitError as exc:  # a message that cannot be read: said, and skipped
                if self.current is not None:
                    self.current.counts.skipped += 1
                self.server.log(f"{self.name}: {kind} message skipped: {exc}")
            except Exception as exc:  # never the server's end: this robot's run stops, the others go on
                logger.error("%s: %s message failed", self.name, kind, exc_info=True, extra=SAID)  # into its run.log
                self.server.log(f"{self.name}: error: {type(exc).__name__}: {exc}; its run is finished")
                self._finish(f"error: {exc}")

    def _camera(self, payload: bytes) -> None:
        cam_id, cam, data = read_camera(payload)
        self.cameras[cam_id] = cam
        self.source = str(data.get("source", ""))
        if data.get("guessed"):
            self.guessed[cam_id] = str(data["guessed"])[:200]

    def _frame(self, payload: bytes) -> None:
        header = read_header(payload)
        current = self.current
        if current is None or header.stream != current.stream:
            if current is not None:
                self._finish("the robot started another stream")
            current = self._open(header.stream)
            current.last_seq = header.seq - 1  # a run counts the gaps inside it, from its first frame
            current.last_at = time.monotonic()
        if header.seq <= current.last_seq:  # sent again after a reconnect: answer as before
            current.counts.duplicates += 1
            if header.seq in current.replies:
                self._pub.put(current.replies[header.seq])
            return
        now = time.monotonic()
        ahead = MAX_SEQ_STEP + int(MAX_FPS * (now - current.last_at))
        if header.seq > current.last_seq + ahead:
            raise WireError(f"frame {header.seq} of stream {header.stream!r} is {header.seq - current.last_seq} past "
                            f"the last one ({current.last_seq}); at most {ahead} can be: refused")
        current.counts.gap_frames += header.seq - current.last_seq - 1
        current.last_seq, current.last_at = header.seq, now
        if not header.keep and self._newer_waiting(header):  # behind: the newest frame is the one worth a pose
            current.counts.skipped_newer += 1
            self._answer(current, header.seq, pose_reply(current.stream, header.seq, None, None, {
                "status": "skipped", "reason": "a newer frame was waiting"}, current.counts.as_dict()))
            return
        cam = self._camera_of(header.camera)
        frame = decode_frame(payload, header, cam)
        run = current.run
        guess = self.guessed.get(header.camera)
        run.note_camera(CameraChoice(cam, f"sent by robot {self.name}: {self.source or 'its source'}"
                                     + (f", which guessed it: {guess}" if guess else ""), guessed=guess is not None))
        result = run.process(frame)
        c = current.counts
        c.frames += 1
        c.tracked += result.tracked
        c.lost += not result.tracked
        self._answer(current, header.seq,
                     pose_reply(current.stream, header.seq, frame, result.T_world_cam, result.record.to_dict(), c.as_dict()))
        if current.end_after is not None and header.seq >= current.end_after:
            self._finish("the robot ended its stream")

    def _answer(self, current: RobotRun, seq: int, reply: bytes) -> None:
        """Send frame ``seq``'s reply, kept to be sent again should the frame come again (the last 256)."""
        current.replies[seq] = reply
        while len(current.replies) > 256:
            current.replies.popitem(last=False)
        self._pub.put(reply)

    def _camera_of(self, cam_id: str) -> CameraModel:
        """The camera a frame names, asked of the robot when its camera message was missed."""
        if cam_id not in self.cameras:
            for reply in self.server.z.get(key(self.name, "camera"), timeout=2.0):
                if reply.ok is not None:
                    self._camera(reply.ok.payload.to_bytes())
        if cam_id not in self.cameras:
            raise WireError(f"frame of camera {cam_id}, which the robot did not send")
        return self.cameras[cam_id]

    def _open(self, stream: str) -> RobotRun:
        self.streams += 1
        if self.server.make_view is not None and self.view is None:
            try:
                self.view = self.server.make_view(self.name)
            except SlamkitError as exc:  # (a port taken): the robot is mapped all the same
                self.server.log(f"{self.name}: no live view ({exc}); its run goes on without one")
        folder = self.server.folder_for(self.name)
        run = Run(self.server.config, folder, log=lambda line: self.server.log(f"{self.name}: {line}"),
                  shared=self.server.map, label=f"robot {self.name}: {self.source or 'its source'}, stream {stream}")
        run.open()
        if self.view is not None:
            run.observers.append(self.view)
        run.start()
        self.current = RobotRun(self.name, stream, run, folder, self.source)
        self.server.log(f"{self.name}: stream {stream} -> {folder}")
        return self.current

    def _end(self, payload: bytes) -> None:
        data = read_json(payload, "end message")
        current = self.current
        if current is None or data.get("stream") != current.stream:
            return
        last = data.get("last")
        if isinstance(last, int) and not isinstance(last, bool) and current.last_seq < last <= current.last_seq + QUEUE:
            current.end_after, current.end_said = last, time.monotonic()  # its last frames are still on their way
            return
        self._finish("the robot ended its stream")

    def _finish(self, why: str) -> None:
        current, self.current = self.current, None
        if current is None:
            return
        run = current.run
        run.result.stream = {"robot": self.name, "stream": current.stream, "source": current.source,
                             "ended": why, **current.counts.as_dict()}
        result = run.finish()
        if self.view is not None:
            self.view.close()
            self.view = None
        summary = {"final": True, "stream": current.stream, "run": str(current.folder), "frames": result.frames,
                   "tracked": result.tracked, "lost": result.lost, "mapping_error": result.mapping_failed,
                   **current.counts.as_dict()}
        self._pub.put(json.dumps(summary).encode())
        self.server.log(f"{self.name}: run finished ({why}): {result.frames} frames, {result.tracked} tracked, "
                        f"{current.counts.gap_frames} never arrived -> {current.folder}")

    def _check_idle(self) -> None:
        c = self.current
        if c is not None and c.end_after is not None and time.monotonic() - c.end_said > END_GRACE_S:
            self._finish(f"the robot ended its stream; frames {c.last_seq + 1} to {c.end_after} never arrived")
            return
        if self.current is not None and not self.alive and time.monotonic() - self.idle_since > self.server.idle_timeout_s:
            self._finish(f"the robot was away {self.server.idle_timeout_s:g} s")

    def presence(self, alive: bool) -> None:
        if alive == self.alive:
            return
        self.alive = alive
        self.idle_since = time.monotonic()
        if self.current is not None:
            if not alive:
                self.current.counts.disconnects += 1
            self.server.log(f"{self.name}: {'back' if alive else 'disconnected; its run waits for it'}")

    def close(self) -> None:
        if self._pub is not None:
            self._pub.undeclare()
            self._pub = None


class Server:
    """Serves robots over an open Zenoh ``session``: runs of ``config`` into ``output``; ``log`` gets the lines a
    server operator reads (a robot's stream starts or ends, a message skipped). With ``map`` every run tracks in
    that one map, which ``close`` finishes (the server owns it from here on)."""

    def __init__(self, session: Any, config: ResolvedConfig, output: Path, log: Callable[[str], None] = print,
                 idle_timeout_s: float = 300.0, make_view: Callable[[str], Any] | None = None,
                 max_robots: int = 32, map: SharedMap | None = None) -> None:
        self.z, self.config, self.output = session, config, Path(output)
        self.map = map
        #: a live view for a robot's run (its name given): a RunObserver with a close()
        self.make_view = make_view
        self._log_lock = threading.Lock()
        self._say = log
        self.idle_timeout_s = idle_timeout_s
        self.robots: dict[str, _Robot] = {}
        #: robots served at once; a new name beyond them is refused until one gives its thread back
        self.max_robots = max_robots
        self._refused: set[str] = set()
        self.refused = 0
        self._lock = threading.Lock()
        self.output.mkdir(parents=True, exist_ok=True)
        self._subs = [session.declare_subscriber(f"slamkit/*/{what}", self._on(what)) for what in SERVER_SUBSCRIBES]
        self._presence = session.liveliness().declare_subscriber(PRESENCE, self._on_presence, history=True)
        self._token = session.liveliness().declare_token(f"{SERVER_KEY}/{uuid.uuid4().hex[:12]}")

    def log(self, line: str) -> None:
        with self._log_lock:  # robots' threads say things at once
            self._say(line)

    def folder_for(self, name: str) -> Path:
        folder, n = self.output / name, 1
        while folder.exists() and any(folder.iterdir()):
            n += 1
            folder = self.output / f"{name}.{n}"
        return folder

    def _robot(self, key_expr: str) -> _Robot | None:
        """The robot a key names, made at its first message (under ``_lock``); None where it is refused."""
        name = key_expr.split("/")[1]
        robot = self.robots.get(name)
        if robot is None:
            try:
                check_robot_name(name)
                if len(self.robots) >= self.max_robots:
                    raise SlamkitError(f"robot {name!r}: {self.max_robots} robots are served already "
                                       "(slamkit serve --max-robots)")
            except SlamkitError as exc:
                self._refuse(name, str(exc))
                return None
            robot = self.robots[name] = _Robot(self, name)
        return robot

    def _refuse(self, name: str, why: str) -> None:
        self.refused += 1
        if name in self._refused:
            return
        if len(self._refused) < SAID_REFUSALS:
            self._refused.add(name)
            self.log(f"refused: {why}")
        elif len(self._refused) == SAID_REFUSALS:
            self._refused.add(name)
            self.log(f"refused: {why}; further refusals are counted, not said")

    def retire(self, robot: _Robot) -> bool:
        """Called by an idle robot's thread: whether it is to end (no run, nothing queued, quiet for ``RETIRE_S``);
        if so it is no longer the server's, and its next message makes a new one."""
        with self._lock:
            if robot.current is not None or robot.queue.waiting() or time.monotonic() - robot.last_message < RETIRE_S:
                return False
            if self.robots.get(robot.name) is robot:
                del self.robots[robot.name]
        robot.close()
        return True

    def _on(self, what: str) -> Callable[[Any], None]:
        def callback(sample: Any) -> None:
            with self._lock:  # (offering under the lock: a robot retiring cannot miss the message)
                robot = self._robot(str(sample.key_expr))
                if robot is not None:
                    robot.offer(what, sample.payload.to_bytes())
        return callback

    def _on_presence(self, sample: Any) -> None:
        with self._lock:
            robot = self._robot(str(sample.key_expr))
        if robot is not None:
            robot.presence(str(sample.kind).endswith("PUT"))

    def close(self) -> None:
        """Finish every robot's run (its outputs written) and leave the network."""
        for entity in (*self._subs, self._presence, self._token):
            entity.undeclare()
        with self._lock:
            robots = list(self.robots.values())
        for robot in robots:
            robot.offer("stop", b"")
        for robot in robots:
            robot.thread.join()
            robot.close()
        if self.map is not None:
            self._close_map(self.map)

    def _close_map(self, shared: SharedMap) -> None:
        """The shared map finished once every robot's run has: its outputs, the file's final poses."""
        try:
            mapped = shared.close()
        except SlamkitError as exc:
            self.log(f"map: error: {exc}; {shared.map.path} keeps what was committed")
            return
        if mapped is not None:
            self.log(f"map: {len(mapped.keyframe_poses)} keyframes -> {shared.map.path}; the map's outputs in "
                     f"{shared.outputs.folder}")
