"""Loop-closure candidates from a global image descriptor with a nearest-neighbour index."""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from slamkit.plugin import Features, PlaceRecognizer, PluginConfig, PluginRegistry, RGBDFrame, hookimpl


class ThumbnailConfig(PluginConfig):
    width: int = Field(32, ge=8)
    height: int = Field(24, ge=6)
    rebuild_fraction: float = Field(0.25, gt=0, description="rebuild the index when the tail exceeds this share")


class Thumbnail(PlaceRecognizer[ThumbnailConfig]):
    """Global descriptor: a small blurred, normalized grey thumbnail; k-d tree index (cost O(log N) a query).

    The index is rebuilt only when the keyframes added since the last build exceed a fraction of it, so
    building costs O(N log N) over a run; the unindexed tail is searched by brute force.
    """

    name = "thumbnail"

    def __init__(self, config: ThumbnailConfig | None = None) -> None:
        super().__init__(config)
        self._desc: list[np.ndarray] = []
        self._ids: list[int] = []
        self._tree: cKDTree | None = None
        self._indexed = 0

    def describe(self, frame: RGBDFrame) -> np.ndarray:
        c = self.config
        small = cv2.resize(frame.gray, (c.width, c.height), interpolation=cv2.INTER_AREA).astype(np.float32)
        g = np.asarray(cv2.GaussianBlur(small, (0, 0), 1.0), np.float32).ravel()
        g -= g.mean()
        return g / max(float(np.linalg.norm(g)), 1e-6)

    def add(self, kf_id: int, frame: RGBDFrame, features: Features | None) -> None:
        self._desc.append(self.describe(frame))
        self._ids.append(kf_id)
        tail = len(self._desc) - self._indexed
        if tail > max(8, self.config.rebuild_fraction * self._indexed):
            self._tree = cKDTree(np.stack(self._desc))
            self._indexed = len(self._desc)

    def query(self, frame: RGBDFrame, features: Features | None, exclude_after: int, k: int) -> list[tuple[int, float]]:
        if not self._desc:
            return []
        d = self.describe(frame)
        cand: dict[int, float] = {}
        if self._tree is not None:
            kk = min(self._indexed, 4 * k + 8)
            dist, idx = self._tree.query(d, k=kk)
            for dd, ii in zip(np.atleast_1d(dist), np.atleast_1d(idx)):
                if ii < self._indexed:
                    cand[self._ids[ii]] = 1.0 - float(dd) ** 2 / 2  # cosine similarity of unit vectors
        for i in range(self._indexed, len(self._desc)):
            cand[self._ids[i]] = float(self._desc[i] @ d)
        ranked = sorted(((kf, s) for kf, s in cand.items() if kf <= exclude_after), key=lambda x: -x[1])
        return [(kf, max(0.0, s)) for kf, s in ranked[:k]]


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(Thumbnail)
