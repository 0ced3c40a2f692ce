"""TUM RGB-D benchmark folders: ``rgb.txt``, ``depth.txt``, ``rgb/``, ``depth/``, ``groundtruth.txt``."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from slamkit.plugin import PluginRegistry, RGBDFrame, Source, SourceError, SourceSettings, StampedPose, UnreadableFrame, hookimpl
from slamkit.plugin.sources import (
    CameraSpec,
    associate,
    choose_camera,
    decode_image,
    given_depth_latency,
    image_size,
    read_text,
    read_tum,
    resolve_depth_registration,
)


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """``timestamp filename`` lines (comments and blanks skipped), sorted by time. A filename must name a file inside
    the folder: an absolute path or one with ``..`` in it is refused (a list handed over with a recording must not
    make slamkit read, and then write into its run's MCAP, a file elsewhere on the machine)."""
    if not path.exists():
        raise SourceError(f"{path} is missing (a TUM folder needs rgb.txt and depth.txt)")
    stamps: list[float] = []
    names: list[str] = []
    for no, line in enumerate(read_text(path, "list", SourceError).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            stamp, name = float(parts[0]), parts[1]
        except (ValueError, IndexError):
            raise SourceError(f"{path}:{no}: expected 'timestamp filename', got {s!r}") from None
        listed = PurePosixPath(name)
        if listed.is_absolute() or ".." in listed.parts:
            raise SourceError(f"{path}:{no}: {name!r} is not a file inside the recording's folder (an absolute path "
                              "or '..'); list the images by their paths relative to the folder")
        stamps.append(stamp)
        names.append(name)
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps)[order], [names[i] for i in order]


class TumConfig(SourceSettings):
    path: Path | None = Field(None, description="the TUM folder (set from RECORDING)")
    camera: CameraSpec = Field(
        "auto", description="freiburg1|freiburg2|freiburg3|ros_default|auto|camera.yaml path|mapping"
    )
    max_dt: float = Field(0.02, gt=0, description="max colour/depth timestamp difference (s)")
    timestamp: Literal["depth", "rgb"] = Field(
        "depth", description="stamp each frame with its depth image's capture time or its colour image's stamp "
        "(they differ by up to max_dt)"
    )
    depth_latency_s: float | None = Field(
        None, ge=-0.1, le=0.1, description="depth images were taken this long before their stamps, on the colour "
        "stamps' clock (`slamkit calibrate latency` measures it); colour and depth are paired by capture time "
        "(default: the camera file's depth_latency_s, else what pipeline.depth_latency says)"
    )


class TumSource(Source[TumConfig]):
    """TUM RGB-D layout folder, colour/depth associated by nearest timestamp (the depth's corrected by its latency),
    ground truth when present."""

    name = "tum"

    @classmethod
    def probe(cls, path: Path) -> bool:
        return path.is_dir() and (path / "rgb.txt").exists() and (path / "depth.txt").exists()

    def __init__(self, config: TumConfig | None = None) -> None:
        super().__init__(config)
        cfg = self.config
        if cfg.path is None:
            raise SourceError("tum source: no folder given (pass RECORDING or --set source.path=DIR)")
        self.root = Path(cfg.path)
        if not self.root.is_dir():
            raise SourceError(f"TUM folder {self.root} does not exist")
        self.camera_choice = choose_camera(cfg.camera, self.root)
        self.camera = self.camera_choice.camera
        self.depth_registration = resolve_depth_registration(cfg.camera, self.camera, self.root)
        t_rgb, rgb = read_file_list(self.root / "rgb.txt")
        t_depth, depth = read_file_list(self.root / "depth.txt")
        given = cfg.depth_latency_s if cfg.depth_latency_s is not None else given_depth_latency(cfg.camera, self.root)
        self.depth_latency_s, self.depth_latency_given = given or 0.0, given is not None
        captured = t_depth - self.depth_latency_s
        i, j = associate(t_rgb, captured, cfg.max_dt)
        if len(i) == 0:
            raise SourceError(f"{self.root}: no colour/depth pair within {cfg.max_dt} s")
        if cfg.start >= len(i):
            raise SourceError(f"{self.root}: source.start={cfg.start} is past the end (it has {len(i)} frames)")
        sel = slice(cfg.start, None, cfg.stride)
        stamps = captured[j] if cfg.timestamp == "depth" else t_rgb[i]
        self._pairs = [(float(s), rgb[a], depth[b], float(t_rgb[a]), float(t_depth[b]))
                       for s, a, b in zip(stamps[sel], i[sel], j[sel])]

    def __len__(self) -> int:
        return len(self._pairs)

    def frames(self) -> Iterator[RGBDFrame | UnreadableFrame]:
        read_one = False
        for index, (stamp, rgb_name, depth_name, color_stamp, depth_stamp) in enumerate(self._pairs):
            try:
                color, depth = self._read(rgb_name, depth_name)
            except ValueError as exc:
                yield self.config.unreadable(index, stamp, f"frame {index}: {exc}")
                continue
            except SourceError as exc:
                if not read_one:  # nothing of the recording fits the camera: the camera is wrong, not a frame
                    raise
                yield self.config.unreadable(index, stamp, f"frame {index}: {exc}")
                continue
            read_one = True
            meta = {"rgb": rgb_name, "depth": depth_name}
            yield RGBDFrame(index, stamp, color, depth, self.camera, meta, color_stamp, depth_stamp)

    def _read(self, rgb_name: str, depth_name: str) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """One frame's images: ValueError for a damaged or missing file, SourceError for one that does not fit the
        camera (each checked from its header before it is decoded)."""
        cam, reg = self.camera, self.depth_registration
        depth_cam = reg.depth_camera if reg is not None else cam
        color = self._image(rgb_name, cv2.IMREAD_COLOR, (cam.width, cam.height))
        raw = self._image(depth_name, cv2.IMREAD_UNCHANGED, (depth_cam.width, depth_cam.height))
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise ValueError(f"{self.root / depth_name}: depth must be a 16-bit single-channel PNG")
        depth = raw.astype(np.float32) * np.float32(1.0 / cam.depth_scale)
        if reg is not None:
            depth = reg.apply(depth)
        return np.asarray(color, np.uint8), depth

    def _image(self, name: str, flags: int, size: tuple[int, int]) -> NDArray[np.generic]:
        path = self.root / name
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"{path}: {exc.strerror or 'cannot be read'}") from None
        claimed = image_size(data)  # before decoding: a damaged header may claim a huge image
        if claimed is not None and claimed != size:
            raise SourceError(self._misfit(path, claimed, size))
        try:
            img = decode_image(data, flags)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        if (img.shape[1], img.shape[0]) != size:
            raise SourceError(self._misfit(path, (img.shape[1], img.shape[0]), size))
        return img

    def _misfit(self, path: Path, got: tuple[int, int], size: tuple[int, int]) -> str:
        origin = self.camera_choice.origin if self.camera_choice is not None else "source.camera"
        return f"{path}: the image is {got[0]}x{got[1]}, the camera {size[0]}x{size[1]} ({origin}); set source.camera"

    def ground_truth(self) -> list[StampedPose] | None:
        path = self.root / "groundtruth.txt"
        if not path.exists():
            return None
        t, T = read_tum(path)
        return [StampedPose(float(a), b) for a, b in zip(t, T)]


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(TumSource)
