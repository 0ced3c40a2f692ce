"""Writing recordings: any source's frames into a TUM-layout folder (PNG colour, 16-bit PNG depth)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..core.camera import camera_to_dict
from ..core.errors import SourceError
from ..core.types import RGBDFrame, StampedPose
from .trajectory import write_tum

__all__ = ["write_tum_folder"]


def write_tum_folder(
    frames: Iterable[RGBDFrame], out: Path, ground_truth: list[StampedPose] | None = None, depth_scale: float = 5000.0,
    depth_latency_s: float | None = None,
) -> int:
    """Write frames as a TUM RGB-D folder (with ``camera.yaml`` and ``groundtruth.txt``); returns the count.

    Each list carries its own image's stamp (``RGBDFrame.stamps``); ``depth_latency_s``, where the source knows the
    depth images' latency behind those stamps, goes into ``camera.yaml``.
    Depth is stored as uint16 ``round(metres * depth_scale)`` (TUM: 5000 per metre), 0 where invalid.
    Files are written as frames arrive (bounded memory); the lists are flushed per frame.
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise SourceError(f"output folder {out} exists and is not empty; choose a new --out")
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    n = 0
    camera = None
    with open(out / "rgb.txt", "w") as rgb_list, open(out / "depth.txt", "w") as depth_list:
        rgb_list.write("# colour images\n# timestamp filename\n")
        depth_list.write("# depth images (uint16, value / depth_scale = metres)\n# timestamp filename\n")
        for frame in frames:
            name = f"{n:06d}.png"  # the lists carry the timestamps
            cv2.imwrite(str(out / "rgb" / name), frame.color)
            raw = np.clip(np.round(frame.depth_m.astype(np.float64) * depth_scale), 0, 65535).astype(np.uint16)
            cv2.imwrite(str(out / "depth" / name), raw)
            t_color, t_depth = frame.stamps
            rgb_list.write(f"{t_color:.6f} rgb/{name}\n")
            depth_list.write(f"{t_depth:.6f} depth/{name}\n")
            rgb_list.flush()
            depth_list.flush()
            camera = frame.camera
            n += 1
    if camera is not None:
        cam = camera_to_dict(camera)
        cam["depth_scale"] = depth_scale
        if depth_latency_s is not None:
            cam["depth_latency_s"] = depth_latency_s
        (out / "camera.yaml").write_text(yaml.safe_dump(cam, sort_keys=False))
    if ground_truth:
        write_tum(out / "groundtruth.txt", ground_truth)
    return n
