"""OpenCV keypoint detectors and descriptors: SIFT (optionally RootSIFT), ORB, and the others the build has."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import FeatureExtractor, Features, FeatureSettings, PluginRegistry, RGBDFrame, hookimpl, lift_frame_pixels

FC = TypeVar("FC", bound=FeatureSettings)


class OpenCVFeatures(FeatureExtractor[FC]):
    """Base: detect and describe on the grey image, lift keypoints to 3D with the depth."""

    binary: ClassVar[bool] = False

    def __init__(self, config: FC | None = None) -> None:
        super().__init__(config)
        self._detector = self._create()

    def _create(self) -> Any:
        raise NotImplementedError

    def _postprocess(self, desc: NDArray[Any]) -> NDArray[Any]:
        return desc

    def extract(self, frame: RGBDFrame) -> Features:
        c = self.config
        gray: Any = frame.gray
        mask: Any = None
        if c.mask_invalid_depth:
            mask = (frame.depth_m > 0).astype(np.uint8) * 255
        if c.image_scale < 1.0:
            gray = cv2.resize(gray, None, fx=c.image_scale, fy=c.image_scale, interpolation=cv2.INTER_AREA)
            if mask is not None:
                mask = cv2.resize(mask, (gray.shape[1], gray.shape[0]), interpolation=cv2.INTER_NEAREST)
        kps, desc = self._detector.detectAndCompute(gray, mask)
        if desc is None or len(kps) == 0:
            return _empty(self.binary)
        if c.max_features and len(kps) > c.max_features:
            order = np.argsort([-k.response for k in kps], kind="stable")[: c.max_features]
            kps = [kps[i] for i in order]
            desc = desc[order]
        uv = np.asarray(cv2.KeyPoint.convert(kps), np.float32)
        if c.image_scale < 1.0:
            uv = ((uv + 0.5) / c.image_scale - 0.5).astype(np.float32, copy=False)
        pts = lift_frame_pixels(frame, uv)
        return Features(
            keypoints_px=uv,
            descriptors=self._postprocess(desc),
            points_cam=pts,
            binary=self.binary,
            sizes=np.array([k.size for k in kps], np.float32),
            responses=np.array([k.response for k in kps], np.float32),
        )


def _empty(binary: bool) -> Features:
    return Features(
        np.zeros((0, 2), np.float32),
        np.zeros((0, 32), np.uint8) if binary else np.zeros((0, 128), np.float32),
        np.zeros((0, 3), np.float32),
        binary,
    )


class SiftConfig(FeatureSettings):
    contrast_threshold: float = Field(0.04, gt=0, description="drops weak keypoints in low-contrast regions (larger: "
                                      "fewer keypoints; OpenCV's contrastThreshold)")
    edge_threshold: float = Field(10.0, gt=0, description="drops edge-like keypoints (larger: more kept; OpenCV's "
                                  "edgeThreshold)")
    sigma: float = Field(1.6, gt=0, description="blur of the first octave's image (lower for soft images)")
    n_octave_layers: int = Field(3, ge=1, description="scale-space layers per octave (Lowe's 3)")
    root_sift: bool = Field(False, description="RootSIFT descriptor (Arandjelovic & Zisserman 2012)")


class Sift(OpenCVFeatures[SiftConfig]):
    """SIFT keypoints and descriptors (the thesis's feature), optional RootSIFT."""

    name = "sift"

    def _create(self) -> Any:
        c = self.config
        return cv2.SIFT.create(
            nfeatures=c.max_features,
            nOctaveLayers=c.n_octave_layers,
            contrastThreshold=c.contrast_threshold,
            edgeThreshold=c.edge_threshold,
            sigma=c.sigma,
        )

    def _postprocess(self, desc: NDArray[Any]) -> NDArray[Any]:
        if not self.config.root_sift:
            # OpenCV's SIFT values are whole numbers 0-255 in float32: as uint8 they take a quarter of the memory
            # (a keyframe's 1000 descriptors: 0.5 -> 0.13 MB), and the matchers read them back exactly
            return desc.astype(np.uint8)
        desc = desc / np.maximum(np.abs(desc).sum(axis=1, keepdims=True), 1e-12)
        return np.asarray(np.sqrt(desc), np.float32)


class OrbConfig(FeatureSettings):
    scale_factor: float = Field(1.2, gt=1.0, description="image pyramid's ratio between levels (2: each level half "
                                "the size; fewer matches across scales)")
    n_levels: int = Field(8, ge=1, description="image pyramid levels")
    fast_threshold: int = Field(20, ge=1, description="FAST corner threshold (lower: more, weaker corners)")
    edge_threshold: int = Field(31, ge=1, description="border in pixels where no keypoint is detected (about the "
                                "descriptor's patch size)")


class Orb(OpenCVFeatures[OrbConfig]):
    """ORB (oriented FAST + rotated BRIEF), binary descriptors; fast."""

    name = "orb"
    binary = True

    def _create(self) -> Any:
        c = self.config
        return cv2.ORB.create(
            nfeatures=c.max_features or 100000,
            scaleFactor=c.scale_factor,
            nlevels=c.n_levels,
            fastThreshold=c.fast_threshold,
            edgeThreshold=c.edge_threshold,
        )


class OptionalOpenCV(OpenCVFeatures[FeatureSettings]):
    """A detector that only some OpenCV builds have (``opencv_class``); registered only where this one has it."""

    opencv_class: ClassVar[str]

    def _create(self) -> Any:
        return getattr(cv2, self.opencv_class).create()


class Brisk(OptionalOpenCV):
    """BRISK keypoints with binary descriptors."""

    name = "brisk"
    binary = True
    opencv_class = "BRISK"


class Kaze(OptionalOpenCV):
    """KAZE nonlinear-scale-space keypoints with float descriptors (slow, accurate)."""

    name = "kaze"
    opencv_class = "KAZE"


class Akaze(OptionalOpenCV):
    """AKAZE keypoints with binary MLDB descriptors."""

    name = "akaze"
    binary = True
    opencv_class = "AKAZE"


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(Sift)
    registry.add(Orb)
    for cls in (Brisk, Kaze, Akaze):
        if hasattr(cv2, cls.opencv_class):
            registry.add(cls)
