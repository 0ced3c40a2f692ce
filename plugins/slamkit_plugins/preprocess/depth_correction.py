"""Depth correction: z_true = sum_k c_k z^k (fitted by `slamkit calibrate depth`), applied to every frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from slamkit.plugin import ConfigError, PluginConfig, PluginRegistry, Preprocessor, RGBDFrame, hookimpl
from slamkit.plugin.sources import read_yaml


class DepthCorrectionConfig(PluginConfig):
    coefficients: list[float] | None = Field(None, description="c0, c1, c2... lowest order first")
    camera_file: Path | None = Field(None, description="a camera file holding depth_correction.coefficients")

    @model_validator(mode="after")
    def _one_source(self) -> DepthCorrectionConfig:
        if (self.coefficients is None) == (self.camera_file is None):
            raise ValueError("give exactly one of coefficients or camera_file")
        return self


class DepthCorrection(Preprocessor[DepthCorrectionConfig]):
    """Polynomial depth correction from calibration (coefficients inline, or a camera file's depth_correction)."""

    name = "depth_correction"

    def __init__(self, config: DepthCorrectionConfig | None = None) -> None:
        super().__init__(config)
        c = self.config
        coeffs = c.coefficients
        if coeffs is None:
            assert c.camera_file is not None
            data = read_yaml(c.camera_file, "depth_correction: camera file", ConfigError) or {}
            if not isinstance(data, dict):
                raise ConfigError(f"depth_correction: camera file {c.camera_file}: expected a mapping")
            coeffs = (data.get("depth_correction") or {}).get("coefficients")
            if not coeffs:
                raise ConfigError(f"depth_correction: {c.camera_file} has no depth_correction.coefficients "
                                  "(write one with `slamkit calibrate depth ... --camera-file FILE`)")
        self.coefficients = np.asarray(coeffs, dtype=np.float64)

    def apply(self, frame: RGBDFrame) -> RGBDFrame:
        z = frame.depth_m
        out = np.polynomial.polynomial.polyval(z.astype(np.float64), self.coefficients).astype(np.float32)
        out[z <= 0] = 0
        return frame.with_depth(out)


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(DepthCorrection)
