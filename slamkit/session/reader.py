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

__all__ = ["Prefetcher", "ReadFrame", "timed_frames"]

#: a frame as the source gave it, with what was done to it ahead of its turn (None: nothing)
ReadFrame = tuple[RGBDFrame | UnreadableFrame, Preprocessed | None]


class Prefetcher:
    """Decodes frames in a reader thread, a few ahead, so decoding overlaps processing (OpenCV's decoders and
    numpy release the GIL); with ``ahead``, the thread also preprocesses each frame (a function of the frame alone,
    so the result is the same as when the tracker does it). Errors are re-raised in the consumer, after the frames
    read before them."""

    _END = object()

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
                frame = next(timed, self._END)
                if frame is self._END:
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
        if item is self._END:
            raise StopIteration
        if isinstance(item, BaseException):
            raise item
        read: ReadFrame = item
        return read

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
