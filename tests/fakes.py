"""Fakes at the seams of the tracker and the mapper: a registrar that registers by a script of true poses, a keyframe
policy, a keyframe index, a place recognizer and a backend that record what they were asked. No images to speak
of, no GTSAM: each behaviour of the state machines in a small test."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slamkit.contract.settings import MappingSettings, PipelineSettings
from slamkit.contract.stages import Backend, KeyframePolicy, PlaceRecognizer, PluginConfig
from slamkit.core.geometry import se3_inverse
from slamkit.core.types import CameraModel, Features, RGBDFrame
from slamkit.frontend.keyframe import Keyframe
from slamkit.frontend.registrar import Observation, RegistrationOutcome

CAMERA = CameraModel(8, 6, 6.0, 6.0, 3.5, 2.5)
INFO = np.eye(6) * 1e4


def frame(index: int, depth: bool = True) -> RGBDFrame:
    """A tiny frame at 30 Hz; ``depth`` False: no reading anywhere."""
    d = np.full((6, 8), 1.0 if depth else 0.0, np.float32)
    return RGBDFrame(index, index / 30.0, np.full((6, 8, 3), 100, np.uint8), d, CAMERA)


def features(n: int = 60) -> Features:
    rng = np.random.default_rng(n)
    return Features(rng.uniform(0, 6, (n, 2)).astype(np.float32), rng.integers(0, 255, (n, 32), dtype=np.uint8),
                    np.column_stack([rng.uniform(-1, 1, (n, 2)), np.ones(n)]).astype(np.float32), binary=True)


def moving(n: int, step_m: float = 0.02) -> dict[int, np.ndarray]:
    """True camera-to-world poses of frames 0..n-1 moving along x."""
    out = {}
    for i in range(n):
        T = np.eye(4)
        T[0, 3] = i * step_m
        out[i] = T
    return out


class FakeRegistrar:
    """Registers a frame to a reference (a keyframe) at the exact relative pose of ``truth`` (frame index ->
    T_world_cam) where ``sees(frame_index, reference_frame_index)``; the overlap falls by 0.1 a frame apart."""

    def __init__(self, truth: dict[int, np.ndarray], sees: Callable[[int, int], bool] = lambda a, b: True) -> None:
        self.truth, self.sees = truth, sees
        self.features = object()  # (flow tracking off; the tracker only asks whether there are features)
        self.registration = None
        self.calls: list[tuple[int, int]] = []
        self.closed = False

    def observe(self, f: RGBDFrame, velocity: Any = None, timed: Any = None, features: bool = True) -> Observation:
        valid = float(np.count_nonzero(f.depth_m > 0)) / f.depth_m.size
        return Observation(f, globals()["features"]() if valid else None, f.index, valid)

    def with_features(self, obs: Observation, timed: Any = None) -> Observation:
        return obs

    def register(self, obs: Observation, ref: Any, guess: np.ndarray, timed: Any = None, matches: Any = None,
                 min_inliers: int = 0) -> RegistrationOutcome:
        a, b = obs.frame.index, ref.frame.index
        self.calls.append((a, b))
        if not self.sees(a, b):
            return RegistrationOutcome(None, None, 0.0, None, "features", n_matches=3, n_inliers=2,
                                       feature_failure="RANSAC found 2 inliers (< 10)")
        T = se3_inverse(self.truth[b]) @ self.truth[a]
        return RegistrationOutcome(T, INFO, max(0.0, 1.0 - 0.1 * abs(a - b)), "features", "features", n_matches=80,
                                   n_inliers=80)

    def close(self) -> None:
        self.closed = True


class OverlapPolicy(KeyframePolicy[PluginConfig]):
    """A new keyframe when the overlap falls below ``threshold``."""

    name = "fake_overlap"

    def __init__(self, threshold: float = 0.65) -> None:
        super().__init__()
        self.threshold = threshold

    def is_keyframe(self, T_kf_cur: np.ndarray, dt: float, overlap: float) -> bool:
        return overlap < self.threshold


@dataclass
class FakeIndex:
    """A ``KeyframeIndex`` over given keyframes; ``alike`` lists (keyframe id, score) for relocalization."""

    keyframes: list[Keyframe] = field(default_factory=list)
    alike: list[tuple[int, float]] | None = None
    touched: list[int] = field(default_factory=list)

    def nearest(self, T_world_cam: np.ndarray, segment: int, n: int = 3) -> list[Keyframe]:
        same = [k for k in self.keyframes if k.segment == segment]
        same.sort(key=lambda k: float(np.linalg.norm(k.T_world_kf[:3, 3] - T_world_cam[:3, 3])))
        return same[:n]

    def look_alike(self, f: RGBDFrame, feats: Features | None, k: int) -> list[tuple[Keyframe, float]] | None:
        if self.alike is None:
            return None
        return [(self.keyframes[i], s) for i, s in self.alike[:k]]

    def touch(self, kf_id: int) -> None:
        self.touched.append(kf_id)

    def __len__(self) -> int:
        return len(self.keyframes)

    def pose(self, kf_id: int) -> np.ndarray:
        return self.keyframes[kf_id].T_world_kf


def keyframe(kf_id: int, index: int, T: np.ndarray, segment: int = 0, ref: int | None = None) -> Keyframe:
    kf = Keyframe(kf_id, frame(index), features(), index, T, segment=segment)
    if ref is not None:
        kf.ref_id, kf.T_prev_kf, kf.information = ref, np.eye(4), INFO
    return kf


class RecordingBackend(Backend[PluginConfig]):
    """Keeps the poses it is given and records every call; ``fail_on`` an edge kind raises there."""

    name = "fake_backend"

    def __init__(self, fail_on: str | None = None) -> None:
        super().__init__()
        self.fail_on = fail_on
        self._poses: dict[int, np.ndarray] = {}
        self.edges: list[tuple[int, int, str]] = []
        self.updates = 0
        self.held: list[int] = []

    def add_keyframe(self, kf_id: int, T_world_kf: np.ndarray) -> None:
        self._poses[kf_id] = np.array(T_world_kf)

    def add_edge(self, a: int, b: int, T_a_b: np.ndarray, information: np.ndarray, kind: str) -> None:
        if kind == self.fail_on:
            raise RuntimeError(f"cannot take a {kind} edge")
        self.edges.append((a, b, kind))

    def hold(self, kf_id: int) -> None:
        self.held.append(kf_id)

    def update(self) -> None:
        self.updates += 1

    def poses(self) -> dict[int, np.ndarray]:
        return dict(self._poses)


class ScriptedPlace(PlaceRecognizer[PluginConfig]):
    """Proposes ``script[frame_index]`` (candidate keyframe ids with scores) when asked about that frame."""

    name = "fake_place"

    def __init__(self, script: dict[int, list[tuple[int, float]]] | None = None) -> None:
        super().__init__()
        self.script = script or {}
        self.added: list[int] = []

    def add(self, kf_id: int, f: RGBDFrame, feats: Features | None) -> None:
        self.added.append(kf_id)

    def query(self, f: RGBDFrame, feats: Features | None, exclude_after: int, k: int) -> list[tuple[int, float]]:
        return [(c, s) for c, s in self.script.get(f.index, []) if c <= exclude_after][:k]


def pipeline(**kw: Any) -> PipelineSettings:
    return PipelineSettings(**{"flow_tracking": False, **kw})


def mapping(**kw: Any) -> MappingSettings:
    return MappingSettings(**{"background": False, "local_edges": 0, "loop_min_separation": 2, **kw})


class RecordingView:
    """A live view's backend that keeps what it was given: the order of frames and keyframes, the graphs."""

    def __init__(self) -> None:
        self.order: list[tuple[str, int]] = []
        self.graphs: list[set[int]] = []

    def start(self, u: Any) -> None:
        self.order.append(("start", -1))

    def frame(self, u: Any) -> None:
        self.order.append(("frame", u.index))

    def keyframe(self, u: Any) -> None:
        assert len(u.points) == len(u.colors) > 100 and u.T_world_kf.shape == (4, 4)
        self.order.append(("keyframe", u.kf_id))

    def graph(self, u: Any) -> None:
        self.graphs.append(set(u.poses))

    def mesh(self, u: Any) -> None:
        pass

    def final(self, u: Any) -> None:
        self.order.append(("final", len(u.map_points)))

    def log(self, level: str, text: str, stamp: float) -> None:
        pass

    def where(self) -> str:
        return "memory"

    def serving(self) -> bool:
        return False

    def republish(self) -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def keyframes(self) -> set[int]:
        return {k for kind, k in self.order if kind == "keyframe"}

