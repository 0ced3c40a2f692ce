"""A depth preprocessor: the depth image median-filtered, missing readings kept missing."""

import cv2
import numpy as np
from pydantic import Field

from slamkit.plugin import PluginConfig, Preprocessor, RGBDFrame


class MedianConfig(PluginConfig):
    kernel: int = Field(5, ge=3, le=5, description="kernel size: 3 or 5 (OpenCV filters float images up to 5)")


class MedianDepth(Preprocessor[MedianConfig]):
    """Median-filter the depth image (5x5 by default)."""

    name = "median_depth"

    def apply(self, frame: RGBDFrame) -> RGBDFrame:
        out = np.asarray(cv2.medianBlur(frame.depth_m, self.config.kernel), np.float32)
        return frame.with_depth(np.where(frame.depth_m > 0, out, np.float32(0)))
