"""Reading a recording ahead of its processing: frames decoded (and preprocessed) in a reader thread."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

from ..core.logs import in_run_context
from ..core.types import RGBDFrame, UnreadableFrame
from ..frontend.registrar import Preprocessed

__all__ = ["Playback", "Prefetcher", "ReadFrame", "timed_frames"]

#: a frame as the source gave it, with what was done to it ahead of its turn (None: nothing)
ReadFrame = tuple[RGBDFrame | UnreadableFrame, Preprocessed | None]
#: the reader's word that the recording has ended
_END = object()


class Prefetcher:
    """Decodes frames in a reader thread, a few ahead, so decoding overlaps processing (OpenCV's decoders and
    numpy release the GIL); with ``ahead``, the thread also preprocesses each frame (a function of the frame alone,
    so the result is the same as when the tracker does it). Errors are re-raised in the consumer, after the frames
    read before them."""

    def __init__(self, frames: Iterator[RGBDFrame | UnreadableFrame], depth: int = 4,
                 ahead: Callable[[RGBDFrame], Preprocessed] | None = None) -> None:
        self._q: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._ahead = ahead
        self._thread = threading.Thread(target=in_run_context(self._run), args=(frames,), name="slamkit-reader",
                                        daemon=True)
        self._thread.start()

    def _run(self, frames: Iterator[RGBDFrame | UnreadableFrame]) -> None:
        try:
            timed = timed_frames(frames)
            while not self._stop.is_set():
                frame = next(timed, _END)
                if frame is _END:
                    self._put(frame)
                    return
                done = self._ahead(frame) if self._ahead is not None and isinstance(frame, RGBDFrame) else None
                self._put((frame, done))
        except BaseException as exc:  # handed to the consumer
            self._put(exc)

    def _put(self, item: Any) -> None:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self) -> Prefetcher:
        return self

    def __next__(self) -> ReadFrame:
        item = self._q.get()
        if item is _END:
            raise StopIteration
        if isinstance(item, BaseException):
            raise item
        read: ReadFrame = item
        return read

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


class Playback:
    """A recording played as a live sensor delivers it: each frame is handed over at its own time (its stamp, at
    ``rate`` times the recording's speed, counted from the first frame's), and a frame the run has not taken when the
    next one is due is dropped, counted in the next frame's ``meta["dropped_before"]`` as a live source counts. What
    a machine would keep of a live sensor at the pipeline's speed; the trajectory then depends on the machine's load,
    as a live sensor's does."""

    def __init__(self, frames: Iterator[RGBDFrame | UnreadableFrame], rate: float) -> None:
        self.rate = rate
        self.dropped = 0
        self._cond = threading.Condition()
        self._slot: Any = None  # the frame due last and not yet taken
        self._end: Any = None  # _END, or the source's exception
        self._stop = threading.Event()
        self._thread = threading.Thread(target=in_run_context(self._run), args=(frames,), name="slamkit-reader",
                                        daemon=True)
        self._thread.start()

    def _run(self, frames: Iterator[RGBDFrame | UnreadableFrame]) -> None:
        end: Any = _END
        try:
            start: tuple[float, float] | None = None
            for frame in timed_frames(frames):
                start = start or (time.monotonic(), frame.timestamp)
                if self._stop.wait(max(0.0, start[0] + (frame.timestamp - start[1]) / self.rate - time.monotonic())):
                    return
                with self._cond:
                    if self._slot is not None:
                        self.dropped += 1
                    self._slot = frame
                    self._cond.notify()
        except BaseException as exc:  # handed to the consumer
            end = exc
        with self._cond:
            self._end = end
            self._cond.notify()

    def __iter__(self) -> Playback:
        return self

    def __next__(self) -> ReadFrame:
        with self._cond:
            self._cond.wait_for(lambda: self._slot is not None or self._end is not None)
            frame, self._slot = self._slot, None
            dropped = self.dropped
        if frame is None:
            if isinstance(self._end, BaseException):
                raise self._end
            raise StopIteration
        if isinstance(frame, RGBDFrame):
            frame = replace(frame, meta={**frame.meta, "dropped_before": dropped})
        return frame, None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def timed_frames(frames: Iterator[RGBDFrame | UnreadableFrame]) -> Iterator[RGBDFrame | UnreadableFrame]:
    """The frames, each with the milliseconds it took to read and decode in its ``meta["decode_ms"]`` (a new frame:
    a frame is not changed once made)."""
    while True:
        t0 = time.perf_counter()
        frame = next(frames, None)
        if frame is None:
            return
        if isinstance(frame, RGBDFrame):
            frame = replace(frame, meta={**frame.meta, "decode_ms": (time.perf_counter() - t0) * 1e3})
        yield frame
