"""Measurements on a run's map: lengths between 3D points (given, or picked by pixel in a frame) and
areas of floor-plan regions, each printed with its unit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.errors import DataError, SourceError
from ..core.geometry import transform_points
from ..core.projection import lift_pixels
from ..core.text import read_yaml
from ..io.trajectory import read_tum
from ..mapping.floorplan import polygon_area_m2
from ..session.session import Session

__all__ = ["accuracy_study", "measure", "parse_point", "world_points"]


def parse_point(text: str, n: int, what: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise DataError(f"{what} {text!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n:
        raise DataError(f"{what} {text!r}: expected {n} comma-separated numbers, got {len(vals)}")
    return np.asarray(vals)


def world_points(run: Path, refs: list[tuple[int, tuple[float, float]]]) -> np.ndarray:
    """World points (run frame) of pixels of frames, each lifted with its frame's depth and placed with the
    run's estimated pose: ``refs`` = [(frame index, (u, v)), ...]."""
    cfg_path = run / "config.yaml"
    if not cfg_path.exists():
        raise DataError(f"{run} has no config.yaml; is it a slamkit run folder?")
    session = Session.open(None, config=cfg_path)
    indices = sorted({i for i, _ in refs})
    try:
        frames = dict(zip(indices, session.frames_by_index(indices)))  # the depth the run mapped with
    except SourceError as exc:
        raise DataError(str(exc)) from None
    t, T = read_tum(run / "trajectory.txt")
    out = np.empty((len(refs), 3))
    for k, (index, uv) in enumerate(refs):
        frame = frames.get(index)
        if frame is None:
            raise DataError(f"the recording has no frame {index}")
        j = int(np.argmin(np.abs(t - frame.timestamp)))
        if abs(t[j] - frame.timestamp) > 1e-4:
            raise DataError(f"frame {index} has no pose in {run / 'trajectory.txt'} (it was not tracked)")
        p = lift_pixels(np.asarray([uv], np.float32), frame.depth_m, frame.camera)
        if not np.isfinite(p).all():
            raise DataError(f"pixel {uv[0]:g},{uv[1]:g} of frame {index} has no depth; pick another")
        out[k] = transform_points(T[j], p)[0]
    return out


def _pixel_points(run: Path, frame_index: int, pixels: list[str]) -> np.ndarray:
    uv = [tuple(parse_point(p, 2, "pixel")) for p in pixels]
    return world_points(run, [(frame_index, (float(u), float(v))) for u, v in uv])


def accuracy_study(run: Path, study: Path) -> list[str]:
    """The thesis's map accuracy: measured against real lengths and areas, per object and overall.

    Study file (YAML):

    ```yaml
    objects:
      - {name: table edge, length_m: 1.20, a: {frame: 0, pixel: [120, 200]}, b: {frame: 30, pixel: [400, 210]}}
      - {name: door, length_m: 0.90, a: {point: [0.1, 0.2, 1.5]}, b: {point: [1.0, 0.2, 1.5]}}
      - {name: rug, area_m2: 2.4, polygon_px: [[10, 10], [200, 10], [200, 150], [10, 150]]}
    ```

    Accuracy per object is 100 (1 - |measured - real| / real) percent.
    """
    data = read_yaml(study, "study file")
    objects = (data or {}).get("objects") if isinstance(data, dict) else None
    if not isinstance(objects, list) or not objects:
        raise DataError(f"study file {study}: expected 'objects:' with a list of lengths or areas")
    refs: list[tuple[int, tuple[float, float]]] = []
    for i, obj in enumerate(objects):
        if not isinstance(obj, dict) or ("length_m" not in obj) == ("area_m2" not in obj):
            raise DataError(f"study file {study}: object {i} needs exactly one of length_m or area_m2")
        if "length_m" in obj:
            for end in ("a", "b"):
                e = obj.get(end) or {}
                if "pixel" in e:
                    refs.append((int(e["frame"]), (float(e["pixel"][0]), float(e["pixel"][1]))))
                elif "point" not in e:
                    raise DataError(f"study file {study}: object {obj.get('name', i)}: {end} needs pixel+frame or point")
    pts = iter(world_points(run, refs)) if refs else iter(())
    cell = None
    lines, acc = [], []
    for i, obj in enumerate(objects):
        name = obj.get("name", f"object {i}")
        if "length_m" in obj:
            ends = [np.asarray(obj[e]["point"], float) if "point" in obj[e] else next(pts) for e in ("a", "b")]
            measured, real, unit = float(np.linalg.norm(ends[0] - ends[1])), float(obj["length_m"]), "m"
        else:
            if cell is None:
                meta = run / "floorplan.json"
                if not meta.exists():
                    raise DataError(f"{run} has no floorplan.json for the area of {name}")
                cell = json.loads(meta.read_text())["cell_m"]
            measured = polygon_area_m2(np.asarray(obj["polygon_px"], float), cell)
            real, unit = float(obj["area_m2"]), "m^2"
        a = 100.0 * (1.0 - abs(measured - real) / real)
        acc.append(a)
        lines.append(f"{name}: measured {measured:.4f} {unit}, real {real:.4f} {unit}, error {measured - real:+.4f} {unit}, "
                     f"accuracy {a:.2f} %")
    lines.append(f"overall: {len(acc)} objects, mean accuracy {np.mean(acc):.2f} %, worst {np.min(acc):.2f} %")
    return lines


def measure(
    run: Path, length: list[str] | None, pixels: list[str] | None, area: list[str] | None, study: str | None = None
) -> list[str]:
    if not run.is_dir():
        raise DataError(f"run folder {run} does not exist")
    out = accuracy_study(run, Path(study)) if study else []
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
        raise DataError("nothing to measure: give --length, --pixels, --area or --study")
    return out
