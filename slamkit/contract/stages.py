"""The stage interfaces a plugin implements, one base class per pipeline stage.

A plugin class derives from a stage base parameterized with its own config model, sets a class-level ``name``
(its YAML ``type:``) and is constructed with a validated config of that model:

```python
class MedianConfig(PluginConfig):
    kernel: int = Field(5, ge=3, description="odd kernel size")

class MedianDepth(Preprocessor[MedianConfig]):
    name = "median_depth"

    def apply(self, frame: RGBDFrame) -> RGBDFrame:
        ...self.config.kernel...  # typed: MedianConfig
```

The type argument is the plugin's ``Config`` (set from it when the class does not set ``Config`` itself). The first
line of the class docstring is its description in ``slamkit plugins``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar, cast, get_args

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict

from ..core.camera import CameraChoice
from ..core.types import (
    BundleProblem,
    BundleSolution,
    Features,
    Matches,
    MotionEstimate,
    RegistrationResult,
    RGBDFrame,
    StampedPose,
    SurfaceMesh,
    UnreadableFrame,
)

__all__ = [
    "Backend",
    "BundleAdjuster",
    "FeatureExtractor",
    "KeyframePolicy",
    "Matcher",
    "MotionEstimator",
    "PlaceRecognizer",
    "Plugin",
    "PluginConfig",
    "Preprocessor",
    "Registration",
    "Sink",
    "Source",
    "SurfaceFusion",
]

F64 = NDArray[np.float64]


class PluginConfig(BaseModel):
    """Base of every plugin's config model: unknown keys are errors, NaN and infinity are refused, values are immutable
    once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


C = TypeVar("C", bound=PluginConfig)
#: what a registration variant prepares a frame into (downsampled cloud, normals, search structures)
P = TypeVar("P")


class Plugin(ABC, Generic[C]):
    """A configured pipeline stage. ``config`` has the plugin's own config type."""

    name: ClassVar[str]
    Config: ClassVar[type[PluginConfig]] = PluginConfig
    config: C

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        declared = next((a for base in cls.__dict__.get("__orig_bases__", ()) for a in get_args(base)
                         if isinstance(a, type) and issubclass(a, PluginConfig)), None)
        if declared is None:
            return
        if "Config" not in cls.__dict__:
            cls.Config = declared
        elif not issubclass(cls.Config, declared):
            raise TypeError(f"{cls.__name__}.Config ({cls.Config.__name__}) is not the {declared.__name__} (or a subclass) "
                            "its base class is parameterized with")

    def __init__(self, config: C | None = None) -> None:
        self.config = config if config is not None else cast(C, self.Config())

    @classmethod
    def description(cls) -> str:
        doc = (cls.__doc__ or "").strip()
        return doc.splitlines()[0] if doc else ""


class Source(Plugin[C]):
    """Yields RGB-D frames in time order."""

    #: a live sensor is read on demand, not ahead (it drops frames itself when the pipeline falls behind)
    live: bool = False
    #: the camera the source uses and where it came from, once known (before the first frame at the latest)
    camera_choice: CameraChoice | None = None
    #: the depth images' latency behind their stamps on the colour clock (s), where the source knows it or pairs
    #: separately stamped colour and depth images itself (a recording: its config's ``depth_latency_s`` field sets
    #: it, and it pairs by capture time); None where it neither knows nor pairs (a device that pairs them itself).
    #: The frames' ``stamps`` are the images' own stamps.
    depth_latency_s: float | None = None
    #: whether that latency is given (the config, a camera file, a recording's metadata) rather than assumed 0
    depth_latency_given: bool = False

    def __init__(self, config: C | None = None) -> None:
        super().__init__(config)
        #: what the user should be told of the recording (damage, gaps), said when the run ends
        self.warnings: list[str] = []

    @classmethod
    def probe(cls, path: Path) -> bool:
        """Whether this source can open the recording at ``path`` (used to detect RECORDING's kind).

        A source that opens paths has a ``path`` field in its config; the session sets it.
        """
        return False

    @abstractmethod
    def frames(self) -> Iterator[RGBDFrame | UnreadableFrame]:
        """Frames in time order. A frame that cannot be read is an ``UnreadableFrame`` in its place (see
        ``SourceSettings.unreadable``); a recording that cannot be read at all raises ``SourceError``."""

    def __len__(self) -> int:
        """Number of frames if known in advance, else 0."""
        return 0

    def ground_truth(self) -> list[StampedPose] | None:
        """Ground-truth camera-to-world poses, if the recording has them."""
        return None

    def close(self) -> None:
        """Release files or devices."""

    def known_depth_latency(self) -> float | None:
        """The depth latency where it is given (what a recording of this source should say of its stamps)."""
        return self.depth_latency_s if self.depth_latency_given else None


class Preprocessor(Plugin[C]):
    """Transforms a frame before feature extraction and registration (depth filtering, undistortion...). The
    result must depend on the frame alone: a run preprocesses frames ahead of their tracking, in its reader thread."""

    @abstractmethod
    def apply(self, frame: RGBDFrame) -> RGBDFrame: ...


class FeatureExtractor(Plugin[C]):
    """Finds keypoints and descriptors in the colour image and lifts them to 3D with depth."""

    @abstractmethod
    def extract(self, frame: RGBDFrame) -> Features: ...


class Matcher(Plugin[C]):
    """Finds putative correspondences from ``query`` (current frame) to ``train`` (reference frame)."""

    @abstractmethod
    def match(self, query: Features, train: Features) -> Matches: ...


class MotionEstimator(Plugin[C]):
    """Rejects outlier matches and estimates the initial relative motion T_train_query."""

    @abstractmethod
    def estimate(self, query: Features, train: Features, matches: Matches, frame: RGBDFrame) -> MotionEstimate: ...


class Registration(Plugin[C], Generic[C, P]):
    """Refines the relative motion of two frames from their depth (an ICP variant).

    ``prepare`` turns a frame into what the variant aligns (``P``: downsampled cloud, normals, k-d tree); the
    pipeline calls it once per frame and reuses the result when that frame becomes the reference.
    """

    @abstractmethod
    def prepare(self, frame: RGBDFrame) -> P: ...

    @abstractmethod
    def register(
        self, source: P, target: P, T_init: F64, correspondences: tuple[F64, F64] | None = None
    ) -> RegistrationResult:
        """Align ``source`` to ``target`` starting at ``T_init`` (T_target_source).

        ``correspondences``: (source Nx3, target Nx3) feature inlier pairs in camera frames, when the
        feature stage found them; variants that seed from matched points use them, others ignore them.
        """

    def evaluate(self, source: P, target: P, T_target_source: F64) -> RegistrationResult | None:
        """Score a given alignment on the prepared clouds (fitness, RMSE) without iterating; None if the
        variant cannot. The pipeline uses it to arbitrate when ICP and the feature estimate disagree."""
        return None

    def release(self, prepared: P) -> None:
        """A keyframe's ``prepared`` has not been used for a while: free what ``register`` and
        ``evaluate`` can rebuild from it (search structures, caches), to bound memory on long runs. It
        must stay usable: a later call rebuilds what it needs, with the same result as before. Another
        thread may be registering against it. The default keeps everything."""


class KeyframePolicy(Plugin[C]):
    """Decides when the current frame becomes the new keyframe (the reference later frames register to)."""

    @abstractmethod
    def is_keyframe(self, T_kf_cur: F64, dt: float, overlap: float) -> bool:
        """``T_kf_cur``: motion since the keyframe; ``dt``: seconds since it; ``overlap``: ICP fitness or
        feature inlier ratio of the current frame against the keyframe (0 when unknown)."""


class Backend(Plugin[C]):
    """Keeps the keyframe pose graph and optimizes it (or keeps the raw chain).

    Keyframe ids are consecutive integers from 0. ``T_a_b`` edges map points of keyframe ``b`` into ``a``.
    ``information`` is 6x6 in (rotation, translation) order (``slamkit.core.information``).
    """

    @abstractmethod
    def add_keyframe(self, kf_id: int, T_world_kf: F64) -> None: ...

    @abstractmethod
    def add_edge(self, a: int, b: int, T_a_b: F64, information: F64, kind: str) -> None:
        """``kind``: "odometry" (consecutive keyframes), "local" (to a recent keyframe), "loop", "revisit"
        (tracking returned to an earlier keyframe), "join" (the first verified edge between two segments: the
        placement it corrects was a guess, so no robust kernel should discount it) or "segment" (no measurement,
        ``information`` all zeros: a new segment's first keyframe placed where tracking was lost, to be kept only
        as a weak prior until a "join" edge places it)."""

    def hold(self, kf_id: int) -> None:
        """Keep keyframe ``kf_id`` where it is now: a saved map's keyframe while a session localizes in it. A
        backend that cannot hold keyframes leaves this as it is (they then move with the new edges)."""

    def update(self) -> None:
        """Called after each new keyframe and its edges (incremental optimization, if any)."""

    @abstractmethod
    def poses(self) -> dict[int, F64]:
        """Current best T_world_kf of every keyframe."""

    def finalize(self) -> dict[int, F64]:
        """Final optimization at the end of the run; returns the final poses."""
        return self.poses()

    def save(self, path: Path) -> Path | None:
        """Write the graph in a standard format (g2o); returns the file written, if any."""
        return None

    def edge_residuals(self) -> list[dict[str, Any]]:
        """Per edge after optimization: endpoints, kind, and its whitened error (for reports)."""
        return []


class BundleAdjuster(Plugin[C]):
    """Refines keyframe poses and landmark positions together from the landmarks' observations (pixels with their
    measured depth) and the keyframes' relative-pose edges: the mapper asks for a local adjustment after each new
    keyframe and a global one at the end of a run."""

    @abstractmethod
    def adjust(self, problem: BundleProblem, *, final: bool) -> BundleSolution:
        """Solve ``problem``; ``final``: the end-of-run adjustment over every keyframe (a solver may then spend
        more iterations). Raise ``RegistrationError`` where it cannot be solved (the mapper then keeps the start)."""


class PlaceRecognizer(Plugin[C]):
    """Proposes earlier keyframes that may show the same place (loop-closure candidates)."""

    @abstractmethod
    def add(self, kf_id: int, frame: RGBDFrame, features: Features | None) -> None: ...

    @abstractmethod
    def query(self, frame: RGBDFrame, features: Features | None, exclude_after: int, k: int) -> list[tuple[int, float]]:
        """Up to ``k`` (kf_id, similarity in [0, 1]) among keyframes with id <= ``exclude_after``, best first. The
        answer must depend on those keyframes only: the mapper may have added newer ones meanwhile (from its
        thread), and tracking must find the same candidates whatever their number."""


class SurfaceFusion(Plugin[C]):
    """Fuses RGB-D frames, each at a pose the mapper gives, into a surface (a TSDF volume, a surfel map).

    The mapper calls it from the surface's own thread only: ``integrate`` frames in order, ``mesh`` when a surface
    is wanted, ``reset`` before fusing again at moved poses (after a loop closure, at the end). The same frames at
    the same poses in the same order must give the same mesh."""

    @abstractmethod
    def integrate(self, frame: RGBDFrame, T_world_cam: F64) -> None:
        """Fuse ``frame`` (its depth in metres, colour, camera) seen from ``T_world_cam``."""

    @abstractmethod
    def mesh(self) -> SurfaceMesh:
        """The surface fused so far, as a coloured triangle mesh in the world frame (empty before any frame)."""

    @abstractmethod
    def reset(self) -> None:
        """Forget every frame fused."""

    def nbytes(self) -> int:
        """Memory the fused surface takes (0: not known)."""
        return 0


class Sink(Plugin[C]):
    """Receives every tracked frame and its pose (visualizers, recorders, exporters), in order, in a thread of its
    own (``open``, ``finish`` and ``close`` in the run's)."""

    def open(self, run_dir: Path) -> None:
        """Called once before the first frame with the run's output folder."""

    @abstractmethod
    def write(self, frame: RGBDFrame, T_world_cam: F64 | None, record: dict[str, Any]) -> None:
        """``T_world_cam`` is None for a frame that could not be tracked."""

    def finish(self, trajectory: list[StampedPose], keyframe_poses: dict[int, F64], T_world_map: F64 | None) -> None:
        """Called once after the pose graph is optimized, before ``close``: every tracked frame's optimized pose,
        each keyframe's, and where slamkit's map frame lies in the ground truth's frame (None: no ground truth).
        Not called when the run stops on an error or its mapping fails."""

    def close(self) -> None:
        """Flush and release; called also when the run stops on an error."""
