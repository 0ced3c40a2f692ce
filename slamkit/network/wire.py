"""What a robot and a server say to each other: frames, the camera, poses (docs/guide/streaming.md).

A frame message is ``b"SKF1"``, a 4-byte big-endian header length, a JSON header, then the colour image and the
depth image, back to back. The header carries the stream's id, a sequence number, the frame's index and both
stamps, the camera's id (the camera itself is sent once per stream and on request), the encodings and the byte
counts, so that a message cut short or damaged is refused before anything is decoded. Colour is zstd-compressed raw
BGR or PNG (both lossless: a server's run equals the robot's offline run) or JPEG; depth is lossless, zstd-compressed
raw 16-bit or a 16-bit PNG, in the sensor's units (``depth_scale`` per metre), so depth round-trips bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import cv2
import numpy as np

from ..core.camera import camera_from_dict, camera_to_dict
from ..core.errors import ConfigError, SlamkitError
from ..core.geometry import quat_xyzw_from_rotation
from ..core.types import CameraModel, RGBDFrame
from ..io.images import decode_image

__all__ = ["ColorFormat", "DepthFormat", "FrameHeader", "WireError", "camera_message", "check_robot_name",
           "decode_frame", "encode_frame", "pose_reply", "read_camera", "read_header", "read_json"]

ColorFormat = Literal["zstd", "png", "jpeg"]
DepthFormat = Literal["png", "zstd"]
MAGIC = b"SKF1"
VERSION = 1
#: a robot's name is one key-expression chunk and one folder name: no path, no Zenoh wildcard
ROBOT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
#: no header is larger; a message that claims one is refused without reading it
MAX_HEADER = 64 * 1024


class WireError(SlamkitError):
    """A message that is not what it claims to be (cut short, damaged, or another program's)."""


def check_robot_name(name: str) -> str:
    """``name`` if it can name a robot: 1-64 letters, digits, ``_`` or ``-``, not starting with ``_`` or ``-``."""
    if not ROBOT_NAME.fullmatch(name):
        raise ConfigError(f"robot name {name!r}: use 1-64 letters, digits, '_' or '-', starting with a letter or "
                          "digit (it names a folder on the server and a Zenoh key)")
    return name


@lru_cache(maxsize=16)
def camera_id(cam: CameraModel) -> str:
    """A short id of a camera's values: a frame names its camera by it (cached: every frame asks)."""
    text = json.dumps(camera_to_dict(cam), sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def camera_message(stream: str, cam: CameraModel, source: str, guessed: str | None = None) -> bytes:
    """The camera message of a stream; ``guessed``: where the robot's source guessed the camera from (the server
    warns as a run does)."""
    return json.dumps({"v": VERSION, "stream": stream, "id": camera_id(cam), "camera": camera_to_dict(cam),
                       "source": source, "guessed": guessed}).encode()


def read_json(payload: bytes, what: str) -> dict[str, Any]:
    """A JSON object message; anything else is a WireError naming ``what``."""
    try:
        data = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise WireError(f"{what}: not a JSON message ({exc})") from None
    if not isinstance(data, dict):
        raise WireError(f"{what}: not a JSON object")
    return data


def read_camera(payload: bytes) -> tuple[str, CameraModel, dict[str, Any]]:
    """(camera id, camera, the whole message) of a camera message."""
    data = read_json(payload, "camera message")
    try:
        cam = camera_from_dict(dict(data["camera"]), "camera message")
        return str(data["id"]), cam, data
    except (KeyError, TypeError, ConfigError) as exc:
        raise WireError(f"camera message: {exc}") from None


@dataclass(frozen=True)
class FrameHeader:
    stream: str
    seq: int
    index: int
    timestamp: float
    color_stamp: float | None
    depth_stamp: float | None
    camera: str
    color: str
    depth: str
    width: int
    height: int
    color_bytes: int
    depth_bytes: int
    captured: float  # the robot's wall clock when it read the frame (latency)
    #: the robot wants this frame tracked even when newer ones wait behind it (``--reliable``); otherwise a server
    #: that falls behind tracks the newest frame and answers the older ones "skipped"
    keep: bool = False

    @classmethod
    def parse(cls, data: dict[str, Any]) -> FrameHeader:
        try:
            h = cls(str(data["stream"]), int(data["seq"]), int(data["index"]), float(data["t"]), _opt(data["tc"]),
                    _opt(data["td"]), str(data["camera"]), str(data["color"]), str(data["depth"]), int(data["w"]),
                    int(data["h"]), int(data["nc"]), int(data["nd"]), float(data["captured"]), data.get("keep") is True)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:  # (OverflowError: a size of Infinity)
            raise WireError(f"frame header: bad or missing field ({exc})") from None
        stamps = (h.timestamp, h.captured, *(x for x in (h.color_stamp, h.depth_stamp) if x is not None))
        if not all(math.isfinite(x) for x in stamps):
            raise WireError(f"frame {h.index}: a stamp that is not a finite number ({stamps})")
        if h.color not in ("zstd", "png", "jpeg") or h.depth not in ("zstd", "png"):
            raise WireError(f"frame {h.index}: unknown encoding colour {h.color!r}, depth {h.depth!r}")
        if min(h.width, h.height, h.color_bytes, h.depth_bytes) <= 0 or h.width * h.height > 16_000_000:
            raise WireError(f"frame {h.index}: impossible size {h.width}x{h.height}")
        return h


def _opt(v: Any) -> float | None:
    return None if v is None else float(v)


def encode_frame(frame: RGBDFrame, stream: str, seq: int, captured: float, color: ColorFormat = "png",
                 depth: DepthFormat = "png", jpeg_quality: int = 90, keep: bool = False) -> bytes:
    """The frame message of ``frame`` (the ``seq``-th of stream ``stream``, read at wall time ``captured``; ``keep``:
    to be tracked even where newer frames wait behind it). zstd is the raw image compressed: lossless like PNG, several
    times faster to encode and decode (colour at level 1: about 1.6 times PNG's size), and what a robot sends by
    default; its checksum, like PNG's CRCs, makes damage an error instead of another image. PNG needs no zstandard
    package."""
    ok, ok2 = True, True
    if color == "zstd":
        bgr = np.ascontiguousarray(frame.color, np.uint8)
        if bgr.ndim != 3 or bgr.shape[2] != 3:
            raise WireError(f"frame {frame.index}: colour of shape {bgr.shape}, not HxWx3")
        cbytes = _zstd().ZstdCompressor(level=1, write_checksum=True).compress(bgr.tobytes())
    else:
        params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if color == "jpeg" else []
        ok, cbuf = cv2.imencode(".jpg" if color == "jpeg" else ".png", frame.color, params)
        cbytes = cbuf.tobytes()
    raw = np.clip(np.round(frame.depth_m.astype(np.float64) * frame.camera.depth_scale), 0, 65535).astype(np.uint16)
    if depth == "png":
        ok2, dbuf = cv2.imencode(".png", raw)
        dbytes = dbuf.tobytes()
    else:
        dbytes = _zstd().ZstdCompressor(level=3, write_checksum=True).compress(raw.astype(">u2").tobytes())
    if not (ok and ok2):
        raise WireError(f"frame {frame.index}: could not be encoded ({color}, {depth})")
    h, w = raw.shape
    tc, td = frame.color_stamp, frame.depth_stamp
    header = json.dumps({"v": VERSION, "stream": stream, "seq": seq, "index": frame.index, "t": frame.timestamp,
                         "tc": tc, "td": td, "camera": camera_id(frame.camera), "color": color, "depth": depth,
                         "w": w, "h": h, "nc": len(cbytes), "nd": len(dbytes), "captured": captured,
                         "keep": keep}).encode()
    return b"".join((MAGIC, struct.pack(">I", len(header)), header, cbytes, dbytes))


def read_header(payload: bytes) -> FrameHeader:
    """The header of a frame message; a message that is not whole is a WireError."""
    if payload[:4] != MAGIC or len(payload) < 8:
        raise WireError("not a slamkit frame message")
    (n,) = struct.unpack(">I", payload[4:8])
    if n > MAX_HEADER or 8 + n > len(payload):
        raise WireError(f"frame message cut short or damaged (header of {n} bytes, message of {len(payload)})")
    header = FrameHeader.parse(read_json(payload[8:8 + n], "frame header"))
    if len(payload) != 8 + n + header.color_bytes + header.depth_bytes:
        raise WireError(f"frame {header.index}: message of {len(payload)} bytes, its header says "
                        f"{8 + n + header.color_bytes + header.depth_bytes} (cut short or damaged)")
    return header


def decode_frame(payload: bytes, header: FrameHeader, cam: CameraModel) -> RGBDFrame:
    """The frame of a message whose header is ``header``, with camera ``cam``."""
    if (cam.width, cam.height) != (header.width, header.height):
        raise WireError(f"frame {header.index}: {header.width}x{header.height}, its camera {cam.width}x{cam.height}")
    start = len(payload) - header.color_bytes - header.depth_bytes
    cdata, ddata = payload[start:start + header.color_bytes], payload[start + header.color_bytes:]
    size = (header.width, header.height)
    try:
        if header.color == "zstd":
            # (a writable array, as OpenCV's decoders give: frombuffer over bytes would be read only)
            color = np.frombuffer(bytearray(_unzstd(cdata, 3 * size[0] * size[1])), np.uint8).reshape(size[1], size[0], 3)
        else:
            color = decode_image(cdata, cv2.IMREAD_COLOR, size)
        if header.depth == "png":
            raw = decode_image(ddata, cv2.IMREAD_UNCHANGED, size)
        else:
            raw = np.frombuffer(_unzstd(ddata, 2 * size[0] * size[1]), ">u2").reshape(size[1], size[0])
    except Exception as exc:  # a damaged image (OpenCV, zstd or numpy raise their own types)
        raise WireError(f"frame {header.index}: image cannot be decoded ({exc})") from None
    if raw.dtype.kind != "u" or raw.dtype.itemsize != 2 or raw.ndim != 2:
        raise WireError(f"frame {header.index}: depth is {raw.dtype}, not 16-bit")
    depth = raw.astype(np.float32) * np.float32(1.0 / cam.depth_scale)  # as the TUM and MCAP sources do
    return RGBDFrame(header.index, header.timestamp, color, depth, cam, color_stamp=header.color_stamp,
                     depth_stamp=header.depth_stamp)


def pose_reply(stream: str, seq: int, frame: RGBDFrame | None, T_world_cam: Any, record: dict[str, Any],
               counts: dict[str, Any]) -> bytes:
    """The server's answer to a frame: its pose (TUM order tx ty tz qx qy qz qw, None when lost), how tracking
    went, and the session's counts."""
    pose = None
    if T_world_cam is not None:
        T = np.asarray(T_world_cam)
        pose = [*map(float, T[:3, 3]), *map(float, quat_xyzw_from_rotation(T[:3, :3]))]
    return json.dumps({"v": VERSION, "stream": stream, "seq": seq, "index": frame.index if frame is not None else None,
                       "t": frame.timestamp if frame is not None else None, "status": record.get("status"),
                       "reason": record.get("reason"), "pose": pose, **counts}).encode()


def _unzstd(data: bytes, n: int) -> bytes:
    """A zstd frame that decompresses to exactly ``n`` bytes. zstandard ignores ``max_output_size`` where the frame
    declares its content size, so a declared size is checked first: a small frame could demand gigabytes."""
    zstd = _zstd()
    declared = zstd.frame_content_size(data)
    if declared not in (-1, n):  # (-1: not declared, and then max_output_size bounds it)
        raise ValueError(f"its zstd frame declares {declared} bytes, the image has {n}")
    out: bytes = zstd.ZstdDecompressor().decompress(data, max_output_size=n)
    if len(out) != n:
        raise ValueError(f"its zstd frame holds {len(out)} bytes, the image has {n}")
    return out


def _zstd() -> Any:
    try:
        import zstandard
    except ImportError:
        raise ConfigError("zstd images need the zstandard package: pip install 'slamkit[stream]'") from None
    return zstandard
