"""Keyframe policies."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import KeyframePolicy, PluginConfig, PluginRegistry, hookimpl
from slamkit.plugin.mapping import rotation_angle_deg


class MotionConfig(PluginConfig):
    translation_m: float = Field(0.10, ge=0, description="new keyframe after this much translation")
    rotation_deg: float = Field(8.0, ge=0, description="... or this much rotation")
    min_overlap: float = Field(0.6, ge=0, le=1, description="... or when overlap drops below this")
    max_interval_s: float | None = Field(None, gt=0, description="... or after this many seconds")


class MotionKeyframes(KeyframePolicy[MotionConfig]):
    """New keyframe after enough motion, too little overlap, or too much time since the last one."""

    name = "motion"

    def is_keyframe(self, T_kf_cur: NDArray[np.float64], dt: float, overlap: float) -> bool:
        c = self.config
        if np.linalg.norm(T_kf_cur[:3, 3]) >= c.translation_m:
            return True
        if rotation_angle_deg(T_kf_cur[:3, :3]) >= c.rotation_deg:
            return True
        if 0 < overlap < c.min_overlap:
            return True
        return c.max_interval_s is not None and dt >= c.max_interval_s


class EveryFrame(KeyframePolicy[PluginConfig]):
    """Every tracked frame becomes the keyframe: plain frame-to-frame odometry (the thesis's chaining)."""

    name = "every_frame"

    def is_keyframe(self, T_kf_cur: NDArray[np.float64], dt: float, overlap: float) -> bool:
        return True


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(MotionKeyframes)
    registry.add(EveryFrame)
