"""Image files and messages: their size read from the header before anything is decoded, so that a damaged or
hostile file that claims a huge image is refused without the memory it would take."""

from __future__ import annotations

import struct
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["ImageSizeError", "decode_image", "image_size"]

_PNG = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers (baseline, progressive, lossless...); C4, C8 and CC are not frames
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class ImageSizeError(ValueError):
    """An image whose header gives another size than the camera's."""


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of a PNG or JPEG image from its header; None when the bytes are neither (or cut before it)."""
    if data[:8] == _PNG:
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data):  # walk the JPEG segments to the first frame header
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        if marker in _SOF:
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return int(w), int(h)
        i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
    return None


def decode_image(data: bytes, flags: int, expect: tuple[int, int] | None = None) -> NDArray[Any]:
    """A PNG or JPEG image decoded with OpenCV (``cv2.IMREAD_*`` ``flags``). Its header is checked against ``expect``
    (width, height) before decoding: a size that differs raises ImageSizeError, bytes that do not decode ValueError.
    With ``expect``, bytes that are not PNG or JPEG are refused undecoded: OpenCV would decode any format it knows,
    and a small BMP or TIFF can claim an image of gigabytes."""
    size = image_size(data)
    if expect is not None and size is None and data:
        raise ValueError("not a PNG or JPEG image (or its header is cut short)")
    if expect is not None and size is not None and size != expect:
        raise ImageSizeError(f"the image is {size[0]}x{size[1]}, the camera {expect[0]}x{expect[1]}")
    if not data:
        raise ValueError("an empty file (0 bytes)")
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as exc:  # OpenCV raises, rather than returning None, for some damaged buffers
        raise ValueError(f"not a readable image ({str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        raise ValueError("not a readable image (damaged, cut short, or not PNG/JPEG)")
    return np.asarray(img)
