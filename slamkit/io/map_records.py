"""The map file's schema and rows: its tables (``docs/map_format.md``), the migrations from older schemas, the
records it reads into, and how arrays, features and images are encoded in its columns."""

from __future__ import annotations

import io
import sqlite3
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..core.errors import MapError
from ..core.types import CameraModel, Features, RGBDFrame
from .images import decode_image

__all__ = ["FORMAT", "LANDMARK_TABLES", "MIGRATIONS", "SCHEMA", "SCHEMA_VERSION", "MapInfo", "SavedEdge",
           "SavedKeyframe", "SessionInfo", "as_int64", "decode_features", "decode_stored_image", "encode_features",
           "encode_images", "from_blob", "to_blob", "utc_now"]

F64 = NDArray[np.float64]

FORMAT = "slamkit-map"
SCHEMA_VERSION = 2
#: a colour image's JPEG quality (the view, a thumbnail place index, re-extracting features)
JPEG_QUALITY = 90

SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sessions (
    id INTEGER PRIMARY KEY,
    started TEXT NOT NULL,
    finished TEXT,
    source TEXT NOT NULL,
    camera TEXT NOT NULL,
    config TEXT NOT NULL,
    summary TEXT
);
CREATE TABLE keyframes (
    id INTEGER PRIMARY KEY,
    session INTEGER NOT NULL REFERENCES sessions(id),
    frame_index INTEGER NOT NULL,
    stamp REAL NOT NULL,
    segment INTEGER NOT NULL,
    pose BLOB NOT NULL,
    velocity BLOB,
    depth_png BLOB NOT NULL,
    color_jpeg BLOB NOT NULL,
    features BLOB
);
CREATE TABLE edges (
    id INTEGER PRIMARY KEY,
    session INTEGER NOT NULL REFERENCES sessions(id),
    a INTEGER NOT NULL REFERENCES keyframes(id),
    b INTEGER NOT NULL REFERENCES keyframes(id),
    kind TEXT NOT NULL,
    transform BLOB NOT NULL,
    information BLOB NOT NULL
);
CREATE TABLE frames (
    session INTEGER NOT NULL REFERENCES sessions(id),
    stamp REAL NOT NULL,
    keyframe INTEGER NOT NULL REFERENCES keyframes(id),
    pose_in_keyframe BLOB NOT NULL
);
CREATE INDEX keyframes_session ON keyframes(session);
CREATE INDEX frames_session ON frames(session);
CREATE INDEX edges_session ON edges(session);
"""

#: schema 2: the bundle adjustment's landmarks (positions in their anchor keyframe's camera frame; the descriptor is
#: a feature of a keyframe) and their observations
LANDMARK_TABLES = """
CREATE TABLE landmarks (
    id INTEGER PRIMARY KEY,
    anchor INTEGER NOT NULL REFERENCES keyframes(id),
    x REAL NOT NULL,
    y REAL NOT NULL,
    z REAL NOT NULL,
    descriptor_keyframe INTEGER NOT NULL REFERENCES keyframes(id),
    descriptor_feature INTEGER NOT NULL,
    visible INTEGER NOT NULL,
    found INTEGER NOT NULL
);
CREATE TABLE observations (
    landmark INTEGER NOT NULL REFERENCES landmarks(id),
    keyframe INTEGER NOT NULL REFERENCES keyframes(id),
    feature INTEGER NOT NULL,
    u REAL NOT NULL,
    v REAL NOT NULL,
    depth REAL NOT NULL,
    level INTEGER NOT NULL,
    PRIMARY KEY (keyframe, landmark)
) WITHOUT ROWID;
CREATE INDEX observations_landmark ON observations(landmark);
"""


def add_landmark_tables(conn: sqlite3.Connection) -> None:
    for statement in LANDMARK_TABLES.split(";"):  # (executescript would commit the migration's transaction)
        if statement.strip():
            conn.execute(statement)


#: schema version -> the function that brings a file of that version to the next, inside one transaction
MIGRATIONS: dict[int, Any] = {1: add_landmark_tables}


@dataclass(frozen=True)
class SessionInfo:
    id: int
    started: str
    finished: str | None
    source: str
    camera: CameraModel
    config: str
    keyframes: int
    summary: dict[str, Any] | None


@dataclass(frozen=True)
class SavedKeyframe:
    """A keyframe as the file holds it: ``depth_raw`` in the camera's raw units (``camera.depth_scale`` per metre),
    ``color`` BGR, the pose ``T_map_kf`` in the map's frame."""

    kf_id: int
    session: int
    frame_index: int
    stamp: float
    segment: int
    T_map_kf: F64
    velocity: F64 | None
    depth_raw: NDArray[np.uint16]
    color: NDArray[np.uint8]
    features: Features | None

    def frame(self, camera: CameraModel) -> RGBDFrame:
        """The keyframe's frame as the source gave it (before the depth model and the preprocessors)."""
        depth = self.depth_raw.astype(np.float32) / np.float32(camera.depth_scale)
        return RGBDFrame(self.frame_index, self.stamp, self.color, depth, camera)


@dataclass(frozen=True)
class SavedEdge:
    a: int
    b: int
    kind: str
    T_a_b: F64
    information: F64


@dataclass(frozen=True)
class MapInfo:
    """What ``slamkit map info`` prints."""

    path: Path
    schema: int
    created_by: str
    sessions: list[SessionInfo]
    keyframes: int
    edges: dict[str, int]
    extent_m: tuple[F64, F64] | None  # (min, max) corner of the keyframe positions
    file_bytes: int
    landmarks: int = 0
    observations: int = 0

    def lines(self) -> list[str]:
        kb = self.file_bytes / max(self.keyframes, 1) / 1024
        out = [f"{self.path}: slamkit map, schema {self.schema} (written by slamkit {self.created_by}), "
               f"{self.file_bytes / 1e6:.1f} MB, {kb:.0f} kB per keyframe",
               f"{len(self.sessions)} session(s), {self.keyframes} keyframes, edges: "
               + (", ".join(f"{n} {k}" for k, n in sorted(self.edges.items())) or "none"),
               f"{self.landmarks} landmarks, {self.observations} observations" + (
                   "" if self.landmarks else " (mapped without bundle adjustment)")]
        if self.extent_m is not None:
            lo, hi = self.extent_m
            out.append("camera positions span " + " x ".join(f"{d:.2f}" for d in hi - lo) + " m")
        for s in self.sessions:
            state = "finished " + s.finished if s.finished else "not finished (stopped or killed)"
            out.append(f"  session {s.id}: {s.keyframes} keyframes from {s.source}, started {s.started}, {state}")
        return out


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def from_blob(blob: bytes, shape: tuple[int, ...]) -> F64:
    out: F64 = np.frombuffer(blob, "<f8").reshape(shape).astype(np.float64)
    return out


def to_blob(a: F64) -> bytes:
    return np.ascontiguousarray(a, "<f8").tobytes()


def encode_features(f: Features) -> bytes:
    arrays: dict[str, Any] = {"keypoints_px": f.keypoints_px, "descriptors": f.descriptors, "points_cam": f.points_cam,
                              "binary": np.array(f.binary)}
    if f.sizes is not None:
        arrays["sizes"] = f.sizes
    if f.responses is not None:
        arrays["responses"] = f.responses
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def decode_features(blob: bytes) -> Features:
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        return Features(z["keypoints_px"], z["descriptors"], z["points_cam"], bool(z["binary"]),
                        z["sizes"] if "sizes" in z else None, z["responses"] if "responses" in z else None)


def encode_images(frame: RGBDFrame) -> tuple[bytes, bytes]:
    """(depth PNG in raw units, colour JPEG) of a frame as the source gave it."""
    raw = np.rint(np.clip(frame.depth_m, 0, 65535 / frame.camera.depth_scale) * frame.camera.depth_scale)
    ok_d, png = cv2.imencode(".png", raw.astype(np.uint16))
    ok_c, jpg = cv2.imencode(".jpg", frame.color, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not (ok_d and ok_c):
        raise MapError(f"frame {frame.index}: its images could not be encoded for the map file")
    return png.tobytes(), jpg.tobytes()




def as_int64(a: NDArray[Any]) -> NDArray[np.int64]:
    return a.astype(np.int64)  # (ids read as float64 are exact below 2^53)


def decode_stored_image(blob: bytes, flags: int, dtype: Any) -> NDArray[Any]:
    """A keyframe's stored image (ValueError where it does not decode)."""
    return np.asarray(decode_image(blob, flags), dtype)
