"""The thesis's angle between two images: two frames of a recording registered by the pipeline's stages."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..core.errors import SlamkitError
from ..session.session import Session

__all__ = ["RelativePose", "relative_pose"]


@dataclass(frozen=True)
class RelativePose:
    """Frame ``b`` in the camera of frame ``a`` (``T_a_b``), and how the pipeline found it."""

    T_a_b: NDArray[np.float64]
    method: str | None
    n_inliers: int

    @property
    def angle_deg(self) -> float:
        return float(np.degrees(np.linalg.norm(Rotation.from_matrix(self.T_a_b[:3, :3]).as_rotvec())))

    @property
    def axis(self) -> NDArray[np.float64]:
        rv = Rotation.from_matrix(self.T_a_b[:3, :3]).as_rotvec()
        n = float(np.linalg.norm(rv))
        return rv / n if np.degrees(n) > 1e-9 else np.array([0.0, 0.0, 1.0])


def relative_pose(session: Session, a: int, b: int) -> RelativePose:
    """Frames ``a`` and ``b`` of the session's recording registered as the tracker would (``b`` to ``a``, from
    no motion), with the session's stages."""
    fa, fb = session.frames_by_index([a, b], depth_model=False)  # observing applies the depth model
    registrar = session.registrar()
    ref = registrar.observe(fa)
    out = registrar.register(registrar.observe(fb), ref, np.eye(4))
    if out.T is None:
        raise SlamkitError(f"frames {a} and {b} could not be registered: {out.reason}")
    return RelativePose(out.T, out.method, out.n_inliers or 0)
