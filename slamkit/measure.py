"""Measurements on a run's map: lengths between 3D points (given, or picked by pixel in a frame) and
areas of floor-plan regions, each printed with its unit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import DataError
from .floorplan import polygon_area_m2
from .geometry import lift_pixels, transform_points
from .trajectory import read_tum

__all__ = ["measure", "parse_point"]


def parse_point(text: str, n: int, what: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise DataError(f"{what} {text!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n:
        raise DataError(f"{what} {text!r}: expected {n} comma-separated numbers, got {len(vals)}")
    return np.asarray(vals)


def _pixel_points(run: Path, frame_index: int, pixels: list[str]) -> np.ndarray:
    """World points of pixels of frame ``frame_index`` of the run's recording, using the run's trajectory."""
    from .config import load_config
    from .registry import PluginCatalog

    cfg_path = run / "config.yaml"
    if not cfg_path.exists():
        raise DataError(f"{run} has no config.yaml; is it a slamkit run folder?")
    config = load_config(cfg_path, [], PluginCatalog())
    source = config.build_source()
    try:
        frame = next((f for f in source.frames() if f.index == frame_index), None)
    finally:
        source.close()
    if frame is None:
        raise DataError(f"the recording has no frame {frame_index}")
    t, T = read_tum(run / "trajectory.txt")
    k = int(np.argmin(np.abs(t - frame.timestamp)))
    if abs(t[k] - frame.timestamp) > 1e-4:
        raise DataError(f"frame {frame_index} has no pose in {run / 'trajectory.txt'} (it was not tracked)")
    uv = np.stack([parse_point(p, 2, "pixel") for p in pixels]).astype(np.float32)
    pts = lift_pixels(uv, frame.depth_m, frame.camera)
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise DataError(f"pixel {pixels[int(np.argmax(bad))]} of frame {frame_index} has no depth; pick another")
    return transform_points(T[k], pts)


def measure(run: Path, length: list[str] | None, pixels: list[str] | None, area: list[str] | None) -> list[str]:
    if not run.is_dir():
        raise DataError(f"run folder {run} does not exist")
    out = []
    if length:
        a, b = (parse_point(p, 3, "point") for p in length)
        out.append(f"length: {np.linalg.norm(a - b):.4f} m")
    if pixels:
        p = _pixel_points(run, int(pixels[0]), pixels[1:])
        out.append(f"length: {np.linalg.norm(p[0] - p[1]):.4f} m (frame {pixels[0]}, pixels {pixels[1]} to {pixels[2]})")
    if area:
        meta_path = run / "floorplan.json"
        if not meta_path.exists():
            raise DataError(f"{run} has no floorplan.json (it is written by runs with a map)")
        if len(area) < 3:
            raise DataError(f"an area needs at least 3 polygon corners, got {len(area)}")
        meta = json.loads(meta_path.read_text())
        poly = np.stack([parse_point(p, 2, "floor-plan pixel") for p in area])
        out.append(f"area: {polygon_area_m2(poly, meta['cell_m']):.4f} m^2")
    if not out:
        raise DataError("nothing to measure: give --length, --pixels or --area")
    return out
