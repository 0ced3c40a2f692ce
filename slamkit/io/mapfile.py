"""The map file: one SQLite database that keeps a map across sessions (RTAB-Map keeps its maps the same way).

Per session: what was mapped, its camera and the resolved config that made it. Per keyframe: its pose in the map's
frame, its images as the sensor gave them (depth a lossless 16-bit PNG in the camera's raw units, colour a JPEG),
its features (keypoints, descriptors, their 3D points) and the motion its depth was deskewed by. Every pose-graph
edge with its information matrix. The bundle adjustment's landmarks and their observations (schema 2). The
place-recognition index and the registration structures are rebuilt from these when the map is opened (they are
functions of the features and the depth). The layout is ``docs/map_format.md``'s.

The file is written as a run goes: each keyframe the mapper adds is one transaction (its row, its edges, and every
keyframe's current pose), so a run killed at any moment (SIGKILL included) leaves a file that opens, with every
keyframe up to the last committed one. A file that is not a map, a damaged one, or one of a newer schema is one
``MapError`` line.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .._version import __version__
from ..core.camera import camera_from_dict, camera_to_dict
from ..core.errors import MapError
from ..core.types import CameraModel, Features, RGBDFrame
from ..mapping.landmarks import LandmarkChanges, LandmarkRows
from .map_records import (
    FORMAT,
    LANDMARK_TABLES,
    MIGRATIONS,
    SCHEMA,
    SCHEMA_VERSION,
    MapInfo,
    SavedEdge,
    SavedKeyframe,
    SessionInfo,
    as_int64,
    decode_features,
    decode_stored_image,
    encode_features,
    encode_images,
    from_blob,
    to_blob,
    utc_now,
)

__all__ = ["FORMAT", "SCHEMA_VERSION", "MapFile", "MapInfo", "SavedEdge", "SavedKeyframe", "SessionInfo"]

F64 = NDArray[np.float64]


class MapFile:
    """An open map file. ``MapFile.create(path)`` makes a new one, ``MapFile.open(path)`` opens one (read only with
    ``readonly``: the file is not touched, byte for byte). The writer methods are used from one thread at a time
    (the mapper's during a run); each is one transaction."""

    def __init__(self, path: Path, conn: sqlite3.Connection, readonly: bool) -> None:
        self.path, self._conn, self.readonly = path, conn, readonly
        self._lock = threading.Lock()
        #: the file's schema version (older than SCHEMA_VERSION only where opened read only: nothing migrated)
        self.schema = SCHEMA_VERSION

    # -- opening -----------------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path) -> MapFile:
        path = Path(path)
        if path.exists():
            raise MapError(f"{path} exists already: open it to add a session, or choose another name")
        if not path.parent.is_dir():
            raise MapError(f"{path}: the folder {path.parent} does not exist")
        try:
            conn = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
            conn.executescript("BEGIN;" + SCHEMA + LANDMARK_TABLES + "COMMIT;")
            with conn:
                conn.executemany("INSERT INTO meta VALUES (?, ?)", [
                    ("format", FORMAT), ("schema", str(SCHEMA_VERSION)), ("created_by", __version__), ("created", utc_now())])
        except sqlite3.Error as exc:
            path.unlink(missing_ok=True)
            raise MapError(f"{path}: the map file could not be created ({exc})") from None
        return cls(path, conn, readonly=False)

    @classmethod
    def open(cls, path: str | Path, readonly: bool = False) -> MapFile:
        path = Path(path)
        if not path.is_file():
            raise MapError(f"{path}: no such map file" + (" (it is a folder)" if path.is_dir() else ""))
        with path.open("rb") as fh:
            head = fh.read(16)
        if head != b"SQLite format 3\x00":
            raise MapError(f"{path} is not a slamkit map (not an SQLite database)")
        uri = f"{path.resolve().as_uri()}?mode=ro" if readonly else str(path)
        try:
            conn = sqlite3.connect(uri, uri=readonly, check_same_thread=False, isolation_level=None)
            if readonly:
                conn.execute("PRAGMA query_only = ON")
            f = cls(path, conn, readonly)
            f._check()
        except sqlite3.Error as exc:
            raise MapError(f"{path} is damaged ({exc}); a copy taken before the damage, or `slamkit map export` of "
                           "what can be read, is the way back") from None
        return f

    def _check(self) -> None:
        meta = self._meta()
        if meta.get("format") != FORMAT:
            raise MapError(f"{self.path} is an SQLite database but not a slamkit map (no '{FORMAT}' format record)")
        try:
            schema = int(meta.get("schema", ""))
        except ValueError:
            raise MapError(f"{self.path}: its schema version {meta.get('schema')!r} is not a number") from None
        if schema > SCHEMA_VERSION:
            raise MapError(f"{self.path} was written by a newer slamkit ({meta.get('created_by', '?')}, map schema "
                           f"{schema}); this slamkit {__version__} reads schema {SCHEMA_VERSION} and older: upgrade "
                           "slamkit")
        problems = self._conn.execute("PRAGMA quick_check").fetchall()
        if problems != [("ok",)]:
            raise sqlite3.DatabaseError("; ".join(str(p[0]) for p in problems[:3]))
        self.schema = schema
        if schema < SCHEMA_VERSION and not self.readonly:  # (read only, it is read as it is)
            self._migrate(schema)
            self.schema = SCHEMA_VERSION

    def _meta(self) -> dict[str, str]:
        try:
            return dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.OperationalError:  # no such table: some other database
            return {}

    def _migrate(self, schema: int) -> None:
        with self._transaction():
            while schema < SCHEMA_VERSION:
                MIGRATIONS[schema](self._conn)
                schema += 1
            self._conn.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (str(schema),))

    def _transaction(self) -> Any:
        return _Transaction(self)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> MapFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading -----------------------------------------------------------------------------------------
    def sessions(self) -> list[SessionInfo]:
        rows = self._read("SELECT s.id, s.started, s.finished, s.source, s.camera, s.config, s.summary, "
                          "(SELECT COUNT(*) FROM keyframes k WHERE k.session = s.id) FROM sessions s ORDER BY s.id")
        return [SessionInfo(r[0], r[1], r[2], r[3], camera_from_dict(json.loads(r[4]), f"{self.path} session {r[0]}"),
                            r[5], r[7], json.loads(r[6]) if r[6] else None) for r in rows]

    def keyframes(self, session: int | None = None, images: bool = True) -> Iterator[SavedKeyframe]:
        """The saved keyframes in id order (of one ``session``, or all); without ``images`` their images are empty."""
        cols = "id, session, frame_index, stamp, segment, pose, velocity, features" + (
            ", depth_png, color_jpeg" if images else "")
        where = "" if session is None else f" WHERE session = {int(session)}"
        for r in self._read(f"SELECT {cols} FROM keyframes{where} ORDER BY id"):
            try:
                depth = np.zeros((0, 0), np.uint16)
                color = np.zeros((0, 0, 3), np.uint8)
                if images:
                    depth = decode_stored_image(r[8], cv2.IMREAD_UNCHANGED, np.uint16)
                    color = decode_stored_image(r[9], cv2.IMREAD_COLOR, np.uint8)
                yield SavedKeyframe(r[0], r[1], r[2], r[3], r[4], from_blob(r[5], (4, 4)),
                                    None if r[6] is None else from_blob(r[6], (6,)), depth, color,
                                    None if r[7] is None else decode_features(r[7]))
            except (ValueError, KeyError, OSError) as exc:
                raise MapError(f"{self.path}: keyframe {r[0]} is damaged ({exc})") from None

    def poses(self, session: int | None = None) -> list[tuple[int, float, F64]]:
        """(keyframe id, stamp, T_map_kf) of the saved keyframes, in id order."""
        where = "" if session is None else f" WHERE session = {int(session)}"
        return [(r[0], r[1], from_blob(r[2], (4, 4))) for r in self._read(f"SELECT id, stamp, pose FROM keyframes{where} ORDER BY id")]

    def trajectory(self, session: int) -> list[tuple[float, F64]]:
        """Every tracked frame of ``session`` (stamp, T_map_cam), at its keyframe's saved pose."""
        poses = {k: T for k, _, T in self.poses()}
        rows = self._read(f"SELECT stamp, keyframe, pose_in_keyframe FROM frames WHERE session = {int(session)} "
                          "ORDER BY rowid")
        return [(r[0], poses[r[1]] @ from_blob(r[2], (4, 4))) for r in rows if r[1] in poses]

    def edges(self) -> list[SavedEdge]:
        return [SavedEdge(r[0], r[1], r[2], from_blob(r[3], (4, 4)), from_blob(r[4], (6, 6)))
                for r in self._read("SELECT a, b, kind, transform, information FROM edges ORDER BY id")]

    def landmarks(self) -> LandmarkRows:
        """The landmarks and their observations (none in a file of schema 1)."""
        if self.schema < 2:
            return LandmarkRows.empty()
        lm = np.array(self._read("SELECT id, anchor, x, y, z, descriptor_keyframe, descriptor_feature, visible, found "
                                 "FROM landmarks ORDER BY id"), np.float64).reshape(-1, 9)
        obs = np.array(self._read("SELECT landmark, keyframe, feature, u, v, depth, level FROM observations "
                                  "ORDER BY keyframe, landmark"), np.float64).reshape(-1, 7)
        return LandmarkRows(as_int64(lm[:, 0]), as_int64(lm[:, 1]), lm[:, 2:5].copy(), as_int64(lm[:, 5]), as_int64(lm[:, 6]),
                            as_int64(lm[:, 7]), as_int64(lm[:, 8]), as_int64(obs[:, 0]), as_int64(obs[:, 1]), as_int64(obs[:, 2]),
                            obs[:, 3:5].astype(np.float32), obs[:, 5].astype(np.float32), obs[:, 6].astype(np.int8))

    def info(self) -> MapInfo:
        sessions = self.sessions()
        kinds = dict(self._read("SELECT kind, COUNT(*) FROM edges GROUP BY kind"))
        positions = np.array([T[:3, 3] for _, _, T in self.poses()]).reshape(-1, 3)
        extent = (positions.min(0), positions.max(0)) if len(positions) else None
        meta = self._meta()
        landmarks, observations = (self._read("SELECT (SELECT COUNT(*) FROM landmarks), (SELECT COUNT(*) FROM "
                                              "observations)")[0] if self.schema >= 2 else (0, 0))
        return MapInfo(self.path, self.schema, meta.get("created_by", "?"), sessions, len(positions), kinds,
                       extent, self.path.stat().st_size, landmarks, observations)

    def _read(self, sql: str) -> list[Any]:
        try:
            with self._lock:
                return self._conn.execute(sql).fetchall()
        except sqlite3.Error as exc:
            raise MapError(f"{self.path} is damaged ({exc})") from None

    # -- writing -----------------------------------------------------------------------------------------
    def begin_session(self, source: str, camera: CameraModel, config_yaml: str) -> int:
        with self._transaction() as c:
            cur = c.execute("INSERT INTO sessions (started, source, camera, config) VALUES (?, ?, ?, ?)",
                            (utc_now(), source, json.dumps(camera_to_dict(camera)), config_yaml))
            assert cur.lastrowid is not None
            return int(cur.lastrowid)

    def add(self, keyframes: Iterable[tuple[int, int, RGBDFrame, int, F64, F64 | None, Features | None]],
            edges: Iterable[tuple[int, SavedEdge]], poses: dict[int, F64],
            frames: Iterable[tuple[int, float, int, F64]] = (), landmarks: LandmarkChanges | None = None) -> None:
        """One transaction: new keyframes (session, id, the frame as the source gave it, segment, pose, velocity,
        features), new edges (session, edge), the current pose of every keyframe in ``poses``, tracked frames
        (session, stamp, their keyframe, their pose in it) whose keyframes are in the file, and what changed in the
        landmarks."""
        rows = []
        for session, kf_id, frame, segment, T, velocity, feats in keyframes:
            png, jpg = encode_images(frame)
            rows.append((kf_id, session, frame.index, frame.timestamp, segment, to_blob(T),
                         None if velocity is None else to_blob(velocity), png, jpg,
                         None if feats is None else encode_features(feats)))
        with self._transaction() as c:
            c.executemany("INSERT INTO keyframes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
            c.executemany("INSERT INTO edges (session, a, b, kind, transform, information) VALUES (?, ?, ?, ?, ?, ?)",
                          [(session, e.a, e.b, e.kind, to_blob(e.T_a_b), to_blob(e.information)) for session, e in edges])
            c.executemany("UPDATE keyframes SET pose = ? WHERE id = ?", [(to_blob(T), k) for k, T in poses.items()])
            c.executemany("INSERT INTO frames VALUES (?, ?, ?, ?)", [(s, t, k, to_blob(T)) for s, t, k, T in frames])
            _write_landmarks(c, landmarks)

    def finish_session(self, session: int, summary: dict[str, Any], poses: dict[int, F64], segments: dict[int, int],
                       frames: Iterable[tuple[float, int, F64]] = (), landmarks: LandmarkChanges | None = None) -> None:
        """The session's end: every keyframe's final pose and segment (the group it was joined into), the frames
        tracked since the last keyframe, what the final adjustment changed in the landmarks, its summary."""
        with self._transaction() as c:
            c.executemany("INSERT INTO frames VALUES (?, ?, ?, ?)", [(session, t, k, to_blob(T)) for t, k, T in frames])
            _settle(c, poses, segments)
            _write_landmarks(c, landmarks)
            c.execute("UPDATE sessions SET finished = ?, summary = ? WHERE id = ?",
                      (utc_now(), json.dumps(summary, default=str), session))

    def settle(self, poses: dict[int, F64], segments: dict[int, int], landmarks: LandmarkChanges | None = None) -> None:
        """Every keyframe's final pose and segment (and the landmarks' changes), once the sessions that share the map
        have ended."""
        with self._transaction() as c:
            _settle(c, poses, segments)
            _write_landmarks(c, landmarks)

    def append(self, other: MapFile, placed: dict[int, F64], segments: dict[int, int], links: Iterable[SavedEdge],
               note: dict[str, Any]) -> None:
        """``other``'s sessions, keyframes, edges and frames after this file's (ids shifted past this file's), its
        keyframes at ``placed`` poses in this map's frame (keyed by their new ids) in ``segments``, and the ``links``
        found between the two maps, in one transaction. ``note`` goes into each appended session's summary (which
        loses ``T_gt_map``: that was the other map's frame)."""
        kf0 = int(self._read("SELECT COALESCE(MAX(id) + 1, 0) FROM keyframes")[0][0])
        lm0 = int(self._read("SELECT COALESCE(MAX(id) + 1, 0) FROM landmarks")[0][0])
        s0 = int(self._read("SELECT COALESCE(MAX(id), 0) FROM sessions")[0][0])
        sessions = [(s.id + s0, s.started, s.finished, s.source, json.dumps(camera_to_dict(s.camera)), s.config,
                     json.dumps({**{k: v for k, v in (s.summary or {}).items() if k != "T_gt_map"}, **note}, default=str))
                    for s in other.sessions()]
        if self.readonly:
            raise MapError(f"{self.path} is open read only")
        with self._lock:
            self._conn.execute("ATTACH DATABASE ? AS other", (str(other.path),))  # (not inside a transaction)
        try:
            with self._transaction() as c:
                c.executemany("INSERT INTO sessions VALUES (?, ?, ?, ?, ?, ?, ?)", sessions)
                c.execute("INSERT INTO keyframes SELECT id + ?, session + ?, frame_index, stamp, segment, pose, velocity, "
                          "depth_png, color_jpeg, features FROM other.keyframes ORDER BY id", (kf0, s0))
                c.execute("INSERT INTO edges (session, a, b, kind, transform, information) SELECT session + ?, a + ?, "
                          "b + ?, kind, transform, information FROM other.edges ORDER BY id", (s0, kf0, kf0))
                c.execute("INSERT INTO frames SELECT session + ?, stamp, keyframe + ?, pose_in_keyframe FROM "
                          "other.frames ORDER BY rowid", (s0, kf0))
                if other.schema >= 2:  # (its landmarks stay in their anchors' frames: they move with them)
                    c.execute("INSERT INTO landmarks SELECT id + ?, anchor + ?, x, y, z, descriptor_keyframe + ?, "
                              "descriptor_feature, visible, found FROM other.landmarks", (lm0, kf0, kf0))
                    c.execute("INSERT INTO observations SELECT landmark + ?, keyframe + ?, feature, u, v, depth, level "
                              "FROM other.observations", (lm0, kf0))
                _settle(c, placed, segments)
                c.executemany("INSERT INTO edges (session, a, b, kind, transform, information) VALUES "
                              "((SELECT session FROM keyframes WHERE id = ?), ?, ?, ?, ?, ?)",
                              [(e.b, e.a, e.b, e.kind, to_blob(e.T_a_b), to_blob(e.information)) for e in links])
        finally:
            with self._lock:
                self._conn.execute("DETACH DATABASE other")


class _Transaction:
    """``BEGIN IMMEDIATE`` ... ``COMMIT`` (``ROLLBACK`` on an error) under the file's lock; SQLite errors as MapError."""

    def __init__(self, f: MapFile) -> None:
        self.f = f

    def __enter__(self) -> sqlite3.Connection:
        if self.f.readonly:
            raise MapError(f"{self.f.path} is open read only (--localize)")
        self.f._lock.acquire()
        try:
            self.f._conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            self.f._lock.release()
            raise MapError(f"{self.f.path} cannot be written ({exc})") from None
        return self.f._conn

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            if exc_type is None:
                self.f._conn.execute("COMMIT")
            else:
                self.f._conn.execute("ROLLBACK")
        except sqlite3.Error as err:
            raise MapError(f"{self.f.path} cannot be written ({err}); it holds what was committed before") from None
        finally:
            self.f._lock.release()
        if isinstance(exc, sqlite3.Error):
            raise MapError(f"{self.f.path} cannot be written ({exc}); it holds what was committed before") from exc


def _write_landmarks(c: sqlite3.Connection, changes: LandmarkChanges | None) -> None:
    """The landmarks made or changed (replaced), the culled ones deleted, and the observations of the keyframes whose
    observations changed replaced by what they observe now."""
    if not changes:
        return
    r, gone = changes.rows, [(k,) for k in changes.removed.tolist()]
    c.executemany("DELETE FROM observations WHERE keyframe = ?", [(k,) for k in changes.keyframes.tolist()])
    c.executemany("DELETE FROM observations WHERE landmark = ?", gone)
    c.executemany("DELETE FROM landmarks WHERE id = ?", gone)
    c.executemany("INSERT OR REPLACE INTO landmarks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                  zip(r.ids.tolist(), r.anchor.tolist(), *r.p_anchor.T.tolist(), r.desc_kf.tolist(), r.desc_kp.tolist(),
                      r.n_visible.tolist(), r.n_found.tolist()))
    c.executemany("INSERT INTO observations VALUES (?, ?, ?, ?, ?, ?, ?)",
                  zip(r.o_lm.tolist(), r.o_kf.tolist(), r.o_kp.tolist(), *r.o_uv.T.tolist(), r.o_z.tolist(),
                      r.o_scale.tolist()))


def _settle(c: sqlite3.Connection, poses: dict[int, F64], segments: dict[int, int]) -> None:
    c.executemany("UPDATE keyframes SET pose = ?, segment = ? WHERE id = ?",
                  [(to_blob(T), segments[k], k) for k, T in poses.items()])
