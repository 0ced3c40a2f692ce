"""What a run measures of its sensor before it starts: the depth stream's latency behind colour.

A Kinect's colour and depth cameras run unsynchronized and a driver stamps each image when it arrives, so a recording
pairs each colour image with a depth image taken up to a frame period apart; a moving camera turns that into a pose
error. Where the source pairs the images itself by their stamps (a TUM folder, an MCAP file) and nothing says what
the latency is, ``pipeline.depth_latency: estimate`` measures it from the recording's first frames (the motion each
stream sees on its own, ``slamkit.frontend.latency``) and the run pairs the images with it. The estimate is used only
where the motion determines it (a slow or non-turning start leaves the images paired by their stamps), and the run's
``config.yaml`` then holds it, so that the config reproduces the run.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from typing import Any

from ..contract.config import ResolvedConfig
from ..contract.stages import Source
from ..core.errors import SlamkitError
from ..core.types import readable
from ..frontend.latency import estimate_latency_of
from ..frontend.registrar import Registrar

__all__ = ["latency_line", "with_estimated_latency"]


def with_estimated_latency(
    config: ResolvedConfig, source: Source[Any], say: Callable[[str], None] | None = None
) -> tuple[ResolvedConfig, Source[Any], dict[str, Any] | None]:
    """``config`` and ``source`` (built from it), with the source's ``depth_latency_s`` estimated from its first
    frames where ``pipeline.depth_latency`` asks for it and the source pairs its images without a given latency: the
    config with it and a new source built from that (``source`` is closed), or both as they were; and what was
    estimated (None: nothing was). ``say``: a line for the user before it starts (it takes a few seconds)."""
    s = config.pipeline
    if s.depth_latency != "estimate" or source.live or source.depth_latency_s is None or source.depth_latency_given:
        return config, source, None
    t0 = time.perf_counter()
    n = min(s.depth_latency_frames, s.max_frames or s.depth_latency_frames)  # (the run's own frames)
    if say is not None:
        say(f"estimating the depth latency from the first {n} frames (pipeline.depth_latency=given: pair by the stamps)")
    registrar = Registrar.from_config(config)
    try:
        estimate = estimate_latency_of(registrar, itertools.islice(readable(source.frames()), n))
    except SlamkitError as exc:  # too few frames with a rotation, frames without depth: paired by their stamps (a
        # recording that cannot be read fails the run at its first frame as it would have, with the run's context)
        record: dict[str, Any] = {"determined": False, "reason": str(exc), "applied_s": 0.0}
    else:
        record = {**estimate.record(), "applied_s": round(estimate.latency_s, 4) if estimate.determined else 0.0}
    finally:
        registrar.close()
    record.update(frames=n, ms=round((time.perf_counter() - t0) * 1e3, 1))
    if record["determined"]:
        source.close()
        config = config.with_source(depth_latency_s=record["applied_s"])
        source = config.build_source()
    return config, source, {"depth_latency": record}


def latency_line(record: dict[str, Any]) -> str:
    """What the run says of its latency estimate."""
    if not record["determined"]:
        why = record.get("reason") or (f"{record['estimate_ms']:+.1f} ms, bootstrap {record['interval_ms'][0]:+.1f} to "
                                       f"{record['interval_ms'][1]:+.1f} ms")
        return (f"depth latency: not determined by the first {record['frames']} frames ({why}); colour and depth "
                "are paired by their stamps")
    lo, hi = record["interval_ms"]
    return (f"depth latency: {record['estimate_ms']:+.1f} ms (bootstrap {lo:+.1f} to {hi:+.1f}) from the first "
            f"{record['frames']} frames; colour and depth are paired with it (pipeline.depth_latency=given: by their "
            "stamps)")
