"""A coloured triangle mesh as binary glTF 2.0 (``.glb``): how Foxglove's ``ModelPrimitive`` takes a mesh in one
message. Foxglove's ``TriangleListPrimitive`` would need a message object per vertex; a glTF's buffers are the
mesh's own arrays, written as they are."""

from __future__ import annotations

import json
import struct

import numpy as np
from numpy.typing import NDArray

__all__ = ["MEDIA_TYPE", "glb"]

MEDIA_TYPE = "model/gltf-binary"
_FLOAT, _UNSIGNED_BYTE, _UNSIGNED_INT = 5126, 5121, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _padded(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def glb(vertices: NDArray[np.float32], triangles: NDArray[np.int32], colors_rgb: NDArray[np.uint8]) -> bytes:
    """``vertices`` (Nx3, metres), ``triangles`` (Mx3 vertex indices) and per-vertex ``colors_rgb`` (Nx3) as one
    binary glTF: one mesh, one node, unlit vertex colours (a fused surface carries its light in its colours)."""
    v = np.ascontiguousarray(vertices, np.float32)
    rgba = np.empty((len(v), 4), np.uint8)  # (glTF vertex colours of bytes are 4-byte aligned as RGBA)
    rgba[:, :3], rgba[:, 3] = colors_rgb, 255
    idx = np.ascontiguousarray(triangles, np.uint32).ravel()
    parts = [v.tobytes(), rgba.tobytes(), idx.tobytes()]
    offsets = np.cumsum([0, *(len(p) for p in parts)])
    lo, hi = (v.min(axis=0), v.max(axis=0)) if len(v) else (np.zeros(3), np.zeros(3))
    doc = {
        "asset": {"version": "2.0", "generator": "slamkit"},
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "materials": [{"pbrMetallicRoughness": {"metallicFactor": 0.0}, "doubleSided": True,
                       "extensions": {"KHR_materials_unlit": {}}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1}, "indices": 2, "material": 0}]}],
        "buffers": [{"byteLength": int(offsets[-1])}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": int(offsets[0]), "byteLength": len(parts[0]), "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": int(offsets[1]), "byteLength": len(parts[1]), "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": int(offsets[2]), "byteLength": len(parts[2]), "target": _ELEMENT_ARRAY_BUFFER},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": _FLOAT, "count": len(v), "type": "VEC3",
             "min": [float(x) for x in lo], "max": [float(x) for x in hi]},
            {"bufferView": 1, "componentType": _UNSIGNED_BYTE, "normalized": True, "count": len(v), "type": "VEC4"},
            {"bufferView": 2, "componentType": _UNSIGNED_INT, "count": len(idx), "type": "SCALAR"},
        ],
    }
    js = _padded(json.dumps(doc, separators=(",", ":")).encode(), b" ")
    binary = _padded(b"".join(parts), b"\0")
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
