"""Milliseconds per pipeline stage, summed into one record per frame."""

from __future__ import annotations

import time

__all__ = ["StageTimer"]


class StageTimer:
    """``with timer("icp"): ...`` adds the block's milliseconds to ``timings["icp"]``."""

    def __init__(self, timings: dict[str, float] | None = None) -> None:
        self.timings = {} if timings is None else timings

    def __call__(self, stage: str) -> _Stage:
        return _Stage(self.timings, stage)


class _Stage:
    def __init__(self, timings: dict[str, float], stage: str) -> None:
        self.timings, self.stage = timings, stage

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.timings[self.stage] = self.timings.get(self.stage, 0.0) + (time.perf_counter() - self.t0) * 1e3
