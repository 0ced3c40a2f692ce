"""One frame's record: what the tracker decided, what the registration attempts found, what each stage took. Its
owners write it (the tracker its decision, the registrar's observation and outcomes their details, the run and the
mapper their milliseconds); ``to_dict`` is the frame's row in ``stats.json``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .registrar import IcpReport, Observation, RegistrationOutcome, failure_reason

__all__ = ["FrameRecord"]


@dataclass
class FrameRecord:
    """A frame's row. ``status`` "ok" (a pose) or "lost" (``reason`` says why); ``method`` what the pose rests on
    ("icp", "features", "first_frame", "new_segment"); ``keyframe`` and ``segment`` where it is anchored. The
    registration fields are those of the last attempt that reported them (a relocalization's after the keyframe's)."""

    index: int
    timestamp: float
    status: str = "lost"
    reason: str | None = None
    method: str | None = None
    keyframe: int | None = None
    segment: int | None = None
    new_keyframe_id: int | None = None
    # the observation
    valid_depth: float | None = None
    n_keypoints: int | None = None
    deskew_deg_s: float | None = None
    deskew_m_s: float | None = None
    # the registration attempts
    n_matches: int | None = None
    n_inliers: int | None = None
    feature_failure: str | None = None
    initial_guess: str | None = None
    fallback: str | None = None
    icp: IcpReport | None = None
    #: flow tracks of the keyframe's keypoints found in this frame, and "fallback" when too few were left
    n_tracked: int | None = None
    flow: str | None = None
    # returns, relocalization, restarts
    revisited: int | None = None
    relocalized_to: int | None = None
    relocalization: str | None = None
    lost_reason: str | None = None
    note: str | None = None
    #: the source could not read the frame
    unreadable: bool = False
    timings_ms: dict[str, float] = field(default_factory=dict)

    def observed(self, obs: Observation) -> None:
        v = obs.frame.velocity
        if v is not None and obs.frame.camera.depth_readout_s:  # the motion the depth was deskewed by
            self.deskew_deg_s = round(float(np.degrees(np.linalg.norm(v[:3]))), 1)
            self.deskew_m_s = round(float(np.linalg.norm(v[3:6])), 3)
        self.valid_depth = obs.valid_depth
        if obs.features is not None:
            self.n_keypoints = len(obs.features)

    def registered(self, out: RegistrationOutcome) -> None:
        """An attempt's details: each it reports replaces the one before."""
        for name in ("n_matches", "n_inliers", "feature_failure", "fallback", "icp"):
            value = getattr(out, name)
            if value is not None:
                setattr(self, name, value)
        self.initial_guess = out.initial_guess
        if out.method is not None:
            self.method = out.method

    def failure_reason(self) -> str:
        """Why the registration attempts recorded produced no pose (feature and ICP reasons)."""
        return failure_reason(self.feature_failure, self.icp.rejected if self.icp is not None else None)

    def to_dict(self) -> dict[str, Any]:
        """The row in stats.json: the fields that are set."""
        out: dict[str, Any] = {"index": self.index, "timestamp": self.timestamp}
        for name in ("deskew_deg_s", "deskew_m_s", "valid_depth", "n_keypoints", "n_tracked", "n_matches", "n_inliers",
                     "feature_failure", "initial_guess", "fallback"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        if self.icp is not None:
            out["icp"] = self.icp.to_record()
        for name in ("method", "flow", "revisited", "relocalized_to", "relocalization"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        out["status"] = self.status
        for name in ("reason", "keyframe", "segment", "lost_reason", "note"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        if self.new_keyframe_id is not None:
            out["new_keyframe"], out["new_keyframe_id"] = True, self.new_keyframe_id
        if self.unreadable:
            out["unreadable"] = True
        out["timings_ms"] = self.timings_ms
        return out
