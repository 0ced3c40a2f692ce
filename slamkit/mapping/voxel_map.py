"""The fused point map: one centroid and mean colour per occupied voxel."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import voxel_keys

__all__ = ["VoxelMap"]

F64 = NDArray[np.float64]


class VoxelMap:
    """A coloured point map fused on a voxel grid: one centroid and mean colour per occupied voxel.

    Memory is bounded by the occupied volume of the scene, not by how many clouds were added. (small-gicp's voxel
    maps keep no colour, hence this one.)
    """

    def __init__(self, voxel: float) -> None:
        self.voxel = voxel
        self._keys = np.zeros(0, np.int64)
        self._sum = np.zeros((0, 3))
        self._col = np.zeros((0, 3))
        self._n = np.zeros(0)

    def add(self, points_world: F64, colors: NDArray[np.uint8]) -> None:
        if len(points_world) == 0:
            return
        keys = np.concatenate([self._keys, voxel_keys(points_world, self.voxel)])
        uniq, inv = np.unique(keys, return_inverse=True)
        m = len(uniq)
        w = np.concatenate([self._n, np.ones(len(points_world))])
        s = np.concatenate([self._sum, points_world])
        c = np.concatenate([self._col, colors.astype(np.float64)])
        self._n = np.bincount(inv, weights=w, minlength=m).astype(np.float64, copy=False)
        self._sum = np.stack([np.bincount(inv, weights=s[:, a], minlength=m) for a in range(3)], axis=1)
        self._col = np.stack([np.bincount(inv, weights=c[:, a], minlength=m) for a in range(3)], axis=1)
        self._keys = uniq

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def points(self) -> F64:
        out: F64 = self._sum / self._n[:, None]
        return out

    @property
    def colors_bgr(self) -> NDArray[np.uint8]:
        return np.clip(self._col / self._n[:, None], 0, 255).astype(np.uint8)

    @property
    def nbytes(self) -> int:
        return int(self._keys.nbytes + self._sum.nbytes + self._col.nbytes + self._n.nbytes)
