"""The core's own settings (the ``pipeline`` and ``mapping`` sections) and the settings bases that plugins of one
kind share, so that every ICP variant samples a frame the same way and a variant change keeps them."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from ..core.errors import SourceError
from ..core.projection import frame_points
from ..core.types import CameraModel, RGBDFrame, UnreadableFrame
from .stages import PluginConfig

__all__ = ["REFERENCE_WIDTH", "SETTINGS", "FeatureSettings", "IcpSettings", "MappingSettings", "PipelineSettings",
           "SourceSettings"]

class PipelineSettings(BaseModel):
    """The core's own settings: tracking acceptance and run control."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    max_frames: int | None = Field(None, ge=1, description="stop after this many frames")
    min_inliers: int = Field(
        12, ge=3, description="feature inliers needed to accept a feature estimate (with fewer it only seeds ICP, "
        "which must then converge: with pipeline.fallback_must_converge)"
    )
    min_fitness: float = Field(
        0.3, ge=0.0, le=1.0, description="ICP overlap (fraction of points matched) needed to accept ICP"
    )
    max_rmse_m: float = Field(0.05, gt=0, description="ICP RMSE above which the result is rejected")
    max_icp_deviation_m: float = Field(
        0.10,
        gt=0,
        description="when ICP moves further than this from the feature estimate, keep the one that fits the depth better",
    )
    fallback: Literal["constant_velocity", "identity"] = Field(
        "constant_velocity", description="initial guess for ICP when the feature estimate fails"
    )
    fallback_must_converge: bool = Field(
        True, description="reject ICP started from the fallback guess unless it converged (nothing else confirms it)"
    )
    flow_tracking: bool = Field(
        True, description="between keyframes, follow the keyframe's keypoints with optical flow instead of matching"
    )
    flow_min_tracks: int = Field(40, ge=3, description="fewer surviving flow tracks: extract and match features")
    flow_max_tracks: int | None = Field(
        300, ge=3, description="follow at most this many of the keyframe's keypoints with optical flow (an even share "
        "of them; null: all): the tracks seed ICP, and optical flow's cost grows with their number"
    )
    new_segment_after: int = Field(
        15, ge=0, description="after this many frames lost in a row (re-localization included), start a new segment at "
        "the next frame with depth and features, placed where tracking was lost until an edge joins it (0: never)"
    )
    rolling_shutter: bool = Field(
        True, description="undo the depth camera's rolling shutter (camera depth_readout_s) with the source's velocity "
        "or else the motion model's (false: no deskew at all)"
    )
    preload: bool = Field(
        False, description="decode the whole recording before processing (benchmarks: no reader thread sharing the cores)"
    )
    playback_rate: float | None = Field(
        None, gt=0, description="play a recording as a live sensor at this multiple of its own rate: each frame is "
        "handed over at its time, and those the pipeline cannot keep up with are dropped (counted in stats.json "
        "dropped_frames); null: every frame, as fast as the pipeline goes"
    )
    depth_latency: Literal["estimate", "given"] = Field(
        "estimate", description="estimate: where the source pairs colour and depth images by their stamps (a recording) "
        "and no latency is given for it (source.depth_latency_s, the camera file's), measure the depth stream's "
        "latency from the recording's first pipeline.depth_latency_frames frames before the run (`slamkit calibrate "
        "latency`'s method) and pair the images with it where the motion determines it; given: the given latency, "
        "else none"
    )
    depth_latency_frames: int = Field(150, ge=20, description="the frames the depth latency is estimated from")
    progress: bool = Field(True, description="show a progress bar on stderr")


class MappingSettings(BaseModel):
    """The core's mapping settings: extra pose-graph edges, loop-closure verification, map outputs."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    local_edges: int = Field(
        3, ge=0, description="also register each new keyframe to this many earlier ones (besides the odometry edge)"
    )
    revisit: bool = Field(
        True, description="before adding a keyframe, return to an earlier one near the tracked pose if it registers"
    )
    loop_candidates: int = Field(2, ge=0, description="place-recognition candidates verified per keyframe")
    loop_min_separation: int = Field(10, ge=1, description="keyframes between the two ends of a loop")
    loop_min_similarity: float = Field(0.35, ge=0, le=1, description="place-recognition score to try a candidate")
    loop_min_inliers: int = Field(40, ge=6, description="feature inliers a loop closure needs")
    map_voxel_m: float = Field(0.02, gt=0, description="voxel size of the fused map.ply")
    map_max_depth_m: float = Field(3.5, gt=0, description="depth beyond which points are left out of the map")
    floorplan_cell_m: float = Field(0.02, gt=0, description="cell size of floorplan.png")
    background: bool = Field(True, description="process keyframes (graph, loop closure) in a worker thread")
    keyframe_lag_frames: int | None = Field(
        5, ge=1, description="the tracker sees a new keyframe in the map (revisits, relocalization) this many frames "
        "after it was made, waiting there for the mapper if it is behind: the same trajectory on a busy machine as "
        "on an idle one; null: as soon as the mapper has it, never waiting (a live sensor that must not stall)"
    )
    hot_keyframes: int | None = Field(
        10, ge=1, description="keyframes whose registration structures stay in memory: one unused for this many "
        "new keyframes gives them back (the registration rebuilds them if it is used again); null keeps all"
    )
    landmark_search_keyframes: int = Field(
        5, ge=1, description="a new keyframe's features are matched to the landmarks seen by this many recent "
        "keyframes (and by those it has an edge to)"
    )
    landmark_radius_px: float = Field(
        20.0, gt=0, description="search radius around a landmark's projection, at 640 pixels of width (scaled)"
    )
    landmark_ratio: float = Field(0.9, gt=0, le=1, description="best to second-best descriptor distance in the radius")
    landmark_min_found: float = Field(
        0.25, ge=0, le=1, description="a new landmark found in fewer of the keyframes it was in view of is culled"
    )
    surface_every: int = Field(
        3, ge=0, description="the surface (a surface stage) fuses each keyframe and also every n-th frame tracked "
        "against one, up to 4 per keyframe (0: keyframes only)"
    )
    surface_moved_m: float = Field(
        0.02, gt=0, description="fuse the surface again from its frames when a loop closure or an adjustment moves a "
        "fused frame by more than this (translation plus rotation at 1 m)"
    )
    surface_depth: Literal["observed", "sensor"] = Field(
        "observed", description="the depth the surface fuses: observed, as tracking saw it (the camera's depth "
        "model and the preprocessors applied), or sensor, as the source gave it"
    )
    local_ba_keyframes: int = Field(
        6, ge=0, description="keyframes adjusted together after each new one: it and those sharing the most "
        "landmarks with it (bundle_adjustment; 0: only the global adjustment at the end)"
    )


#: the core's own settings sections
SETTINGS: dict[str, type[BaseModel]] = {"pipeline": PipelineSettings, "mapping": MappingSettings}

#: the image width at which ``IcpSettings.pixel_stride`` is given (a Kinect's VGA)
REFERENCE_WIDTH = 640


class IcpSettings(PluginConfig):
    """What every ICP variant has: how a frame's depth is sampled, the correspondence gate, the iteration budget
    and the convergence test. A third-party variant derives its config from it and samples with
    ``sample_points``, so that variants compare on the same points."""

    max_iterations: int = Field(30, ge=1, description="iterations per level")
    max_correspondence_m: float = Field(0.05, gt=0, description="max point distance of a correspondence")
    voxel_m: float = Field(0.02, ge=0, description="voxel size of the downsampled clouds (0: none)")
    pixel_stride: int = Field(
        2, ge=1, description="use every n-th pixel of a 640-pixel-wide image before voxel downsampling; scaled with "
        "the image width (at 320 pixels every round(n/2)-th, at least every pixel), so the sampling on the scene "
        "does not depend on the resolution"
    )
    min_depth_m: float = Field(0.3, ge=0, description="nearest depth used")
    max_depth_m: float = Field(4.0, gt=0, description="farthest depth used")
    translation_eps_m: float = Field(1e-5, gt=0, description="converged when the update moves less")
    rotation_eps_rad: float = Field(1e-5, gt=0, description="... and turns less than this")

    def stride_for(self, camera: CameraModel) -> int:
        """``pixel_stride`` at this camera's width."""
        return max(1, int(self.pixel_stride * camera.width / REFERENCE_WIDTH + 0.5))

    def sample_points(self, frame: RGBDFrame) -> NDArray[np.float32]:
        """The frame's points within the depth range on the stride's pixels, its rolling shutter undone (Nx3,
        camera frame, before voxel downsampling)."""
        return frame_points(frame, self.stride_for(frame.camera), self.min_depth_m, self.max_depth_m)[0]


class FeatureSettings(PluginConfig):
    """What every feature extractor has: how many keypoints, on what image scale, where depth is."""

    mask_invalid_depth: bool = Field(True, description="detect only where depth is valid")
    max_features: int = Field(1000, ge=0, description="keep the strongest N keypoints (0: all)")
    image_scale: float = Field(1.0, gt=0, le=1.0, description="detect on an image downscaled by this factor")


class SourceSettings(PluginConfig):
    """What every source that reads recordings has: where to start, which frames to take, and what to do with a
    frame that cannot be read."""

    start: int = Field(0, ge=0, description="first frame to use (frames count from 0 at the first colour/depth pair)")
    stride: int = Field(1, ge=1, description="use every n-th frame from start")

    on_error: Literal["skip", "stop"] = Field(
        "skip", description="a frame that cannot be read (a damaged or missing image): skip records it lost with its "
        "reason and goes on; stop ends the run with the error"
    )

    def unreadable(self, index: int, timestamp: float, reason: str) -> UnreadableFrame:
        """The place holder a source yields for frame ``index``, or (``on_error: stop``) the SourceError."""
        if self.on_error == "stop":
            raise SourceError(reason)
        return UnreadableFrame(index, timestamp, reason)
