"""Image decoders on the registry, on the images slamkit reads: milliseconds per image (median of every image of
the set, each decoded five times, one thread) to the array slamkit uses (colour BGR uint8, depth uint16), and
whether the pixels equal OpenCV's.

Colour PNG and 16-bit depth PNG are a TUM folder's images (the first 60 of the fr1_xyz excerpt where
``../shared/data`` has it, else the synthetic room's); colour JPEG is the same colour images encoded at quality 90,
as ``slamkit stream --color jpeg`` and the map file keep them. A decoder that is not installed is a row that says
so (``pip install pyspng simplejpeg`` adds the two that are not slamkit's dependencies).

    python benchmarks/decoders.py --write docs/benchmarks/decoders.md
"""

from __future__ import annotations

import argparse
import io
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from _tables import Tables

from slamkit.testing import make_tum_folder

ROOT = Path(__file__).resolve().parents[1]
REPEAT = 5

Decoder = Callable[[bytes], np.ndarray]


def _opencv(flags: int) -> Decoder:
    return lambda data: cv2.imdecode(np.frombuffer(data, np.uint8), flags)


def _pillow(colour: bool) -> Decoder | None:
    try:
        from PIL import Image
    except ImportError:
        return None

    def decode(data: bytes) -> np.ndarray:
        img = np.asarray(Image.open(io.BytesIO(data)))
        return np.ascontiguousarray(img[..., ::-1]) if colour else img.astype(np.uint16, copy=False)
    return decode


def _pyspng(colour: bool) -> Decoder | None:
    try:
        import pyspng
    except ImportError:
        return None
    if colour:
        return lambda data: np.ascontiguousarray(pyspng.load(data)[..., 2::-1])

    def depth(data: bytes) -> np.ndarray:  # (a grey image with transparency comes with its alpha)
        img = pyspng.load(data)
        return np.ascontiguousarray(img[..., 0]) if img.ndim == 3 else img
    return depth


def _simplejpeg() -> Decoder | None:
    try:
        import simplejpeg
    except ImportError:
        return None
    return lambda data: simplejpeg.decode_jpeg(data, colorspace="BGR")


def _zstd_depth() -> tuple[Callable[[bytes], bytes], Decoder] | None:
    """Raw depth compressed by zstd (level 3), as ``slamkit stream --depth zstd`` sends it and as an MCAP chunk
    holds raw depth: (encode a depth PNG's pixels, decode)."""
    try:
        import zstandard
    except ImportError:
        return None
    shape: dict[int, tuple[int, int]] = {}

    def encode(png: bytes) -> bytes:
        raw = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        data = zstandard.ZstdCompressor(level=3).compress(raw.tobytes())
        shape[len(data)] = raw.shape
        return data

    def decode(data: bytes) -> np.ndarray:
        return np.frombuffer(zstandard.ZstdDecompressor().decompress(data), np.uint16).reshape(shape[len(data)])
    return encode, decode


def _images(folder: Path, n: int = 60) -> tuple[list[bytes], list[bytes], list[bytes]]:
    rgb = sorted((folder / "rgb").glob("*.png"))[:n]
    depth = sorted((folder / "depth").glob("*.png"))[:n]
    colour = [p.read_bytes() for p in rgb]
    jpeg = [cv2.imencode(".jpg", cv2.imdecode(np.frombuffer(c, np.uint8), cv2.IMREAD_COLOR),
                         [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for c in colour]
    return colour, [p.read_bytes() for p in depth], jpeg


def _measure(decode: Decoder, images: list[bytes]) -> list[float]:
    per_image = []
    for data in images:
        times = []
        for _ in range(REPEAT):
            t0 = time.perf_counter()
            decode(data)
            times.append((time.perf_counter() - t0) * 1e3)
        per_image.append(min(times))
    return per_image


def _row(echo: Tables, kind: str, name: str, decode: Decoder | None, images: list[bytes], reference: Decoder,
         baseline: list[float] | None) -> list[float] | None:
    if decode is None:
        echo(f"| {kind} | {name} | not installed | | |")
        return None
    diff = max(int(np.abs(decode(d).astype(np.int32) - reference(d).astype(np.int32)).max()) for d in images[:10])
    ms = _measure(decode, images)
    vs = "1.00" if baseline is None else f"{statistics.median(baseline) / statistics.median(ms):.2f}"
    echo(f"| {kind} | {name} | {statistics.median(ms):.2f} | {vs} | {'identical' if diff == 0 else f'max diff {diff}'} |")
    return ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    echo = Tables("Image decoders", __doc__.split("\n\n")[0].replace("\n", " "), args.write)
    folder = ROOT.parent / "shared" / "data" / "tum_fr1_xyz_head150"
    with tempfile.TemporaryDirectory() as tmp:
        if not folder.exists():
            folder = make_tum_folder(Path(tmp) / "room", ["source.n_frames=60", "source.width=640",
                                                          "source.height=480"])
        colour, depth, jpeg = _images(folder)
        h, w = cv2.imdecode(np.frombuffer(colour[0], np.uint8), cv2.IMREAD_COLOR).shape[:2]
        kb = [np.mean([len(x) for x in images]) / 1e3 for images in (colour, depth, jpeg)]
        echo(f"Images: {len(colour)} colour and depth PNGs of `{folder.name}`, {w}x{h}; colour PNG {kb[0]:.0f} kB, "
             f"depth PNG {kb[1]:.0f} kB, colour JPEG q90 {kb[2]:.0f} kB on average.")
        echo("")
        echo("| image | decoder | ms per image | speed vs OpenCV | pixels |")
        echo("|---|---|---|---|---|")
        sets: list[tuple[str, list[bytes], int, list[tuple[str, Any]]]] = [
            ("colour PNG", colour, cv2.IMREAD_COLOR, [("Pillow", _pillow(True)), ("pyspng", _pyspng(True))]),
            ("depth PNG (16-bit)", depth, cv2.IMREAD_UNCHANGED, [("Pillow", _pillow(False)), ("pyspng", _pyspng(False))]),
            ("colour JPEG", jpeg, cv2.IMREAD_COLOR, [("Pillow", _pillow(True)), ("simplejpeg", _simplejpeg())]),
        ]
        for kind, images, flags, others in sets:
            reference = _opencv(flags)
            baseline = _row(echo, kind, "OpenCV", reference, images, reference, None)
            for name, decode in others:
                _row(echo, kind, name, decode, images, reference, baseline)
        zstd = _zstd_depth()
        if zstd is not None:  # the same depth, lossless, another container: its size and its decoding
            encode, decode = zstd
            packed = [encode(d) for d in depth]
            ms = statistics.median(_measure(decode, packed))
            same = all(np.array_equal(decode(z), _opencv(cv2.IMREAD_UNCHANGED)(d)) for z, d in zip(packed[:10], depth))
            echo(f"| depth, raw zstd level 3 ({np.mean([len(z) for z in packed]) / 1e3:.0f} kB) | zstandard | {ms:.2f} | "
                 f"{statistics.median(_measure(_opencv(cv2.IMREAD_UNCHANGED), depth)) / ms:.2f} (vs the PNG) | "
                 f"{'identical' if same else 'differs'} |")
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
