"""Landmarks: 3D map points from the keyframes' features with depth, found again in later keyframes, and the
bundle adjustment problems they make.

A new keyframe's features are matched to the landmarks seen by the keyframes near it in the graph: each landmark
is projected with the keyframe's current pose estimate and takes the keypoint within a radius of its projection
whose descriptor is nearest (ratio test against the second nearest, depth consistent). The keyframe's other
features with depth become new landmarks. A new landmark found in too few of the keyframes it was in view of, or
not seen again within two keyframes, is culled (ORB-SLAM's rule), so the map keeps the points that are found
again.

A landmark is kept in the frame of the keyframe that made it (its anchor): whatever moves the keyframe poses (a
loop closure in the pose graph, a bundle adjustment) moves its landmarks with them, so the landmarks always agree
with the current poses.

A map file keeps the landmarks as rows (``LandmarkRows``): each landmark has an id for good, and its descriptor is
named by the keyframe feature it was taken from, so that the file needs no descriptor of its own. With
``keep_changes`` the map records what changed since it was last asked (``changes()``), which is what the file's
next transaction writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..contract.settings import MappingSettings
from ..core.geometry import se3_from_vector, transform_points
from ..core.projection import lift_color_pixels
from ..core.types import BundleProblem, BundleSolution, CameraModel, Features, RGBDFrame

__all__ = ["Association", "LandmarkChanges", "LandmarkMap", "LandmarkProblem", "LandmarkRows"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
F32 = NDArray[np.float32]

#: the nearest keypoints to a projection that are compared by descriptor
CANDIDATES = 8
#: a match's depth may differ from the landmark's projected depth by this fraction (plus DEPTH_GATE_M)
DEPTH_GATE = 0.1
DEPTH_GATE_M = 0.02
#: descriptor distance of a match at most: Hamming distance over the bits (binary), L2 over the landmark
#: descriptor's norm (float)
MAX_DISTANCE = {True: 0.35, False: 0.6}
#: a new landmark not seen again in this many keyframes after its own is culled
CULL_AFTER = 2
#: landmarks are culled by the found ratio while they are younger than this many keyframes
YOUNG = 4
#: shared landmarks that make a keyframe a neighbour in a local adjustment
MIN_SHARED = 15


@dataclass(frozen=True)
class Association:
    """What a new keyframe did to the map: landmarks in view, found again, made, culled."""

    visible: int
    matched: int
    created: int
    culled: int


#: a landmark's arrays and an observation's, as LandmarkMap and LandmarkRows hold them (one row each)
LANDMARK_FIELDS = ("ids", "anchor", "p_anchor", "desc_kf", "desc_kp", "n_visible", "n_found")
OBSERVATION_FIELDS = ("o_lm", "o_kf", "o_kp", "o_uv", "o_z", "o_scale")


@dataclass(frozen=True, eq=False)
class LandmarkRows:
    """Landmarks and observations as a map file's rows. A landmark: its id, the keyframe it is anchored in
    (``anchor``) and its position in that keyframe's camera frame, the keyframe feature its descriptor is
    (``desc_kf``, ``desc_kp``), how many keyframes it was in view of and found in. An observation: the landmark's
    id (``o_lm``), the keyframe and the index of its feature, the undistorted pixel, the measured depth, the
    keypoint's scale level."""

    ids: I64
    anchor: I64
    p_anchor: F64
    desc_kf: I64
    desc_kp: I64
    n_visible: I64
    n_found: I64
    o_lm: I64
    o_kf: I64
    o_kp: I64
    o_uv: F32
    o_z: F32
    o_scale: NDArray[np.int8]

    @classmethod
    def empty(cls) -> LandmarkRows:
        return cls(*(np.zeros(0, np.int64),) * 2, np.zeros((0, 3)), *(np.zeros(0, np.int64),) * 7,
                   np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int8))

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True, eq=False)
class LandmarkChanges:
    """What changed since the map was last asked: ``rows`` holds the landmarks made or changed and every observation
    of ``keyframes`` (they replace what those keyframes observed before); ``removed``: the ids of culled landmarks."""

    rows: LandmarkRows
    keyframes: I64
    removed: I64

    def __bool__(self) -> bool:
        return bool(len(self.rows) or len(self.keyframes) or len(self.removed))


def _pinhole(points: NDArray[np.floating[Any]], camera: CameraModel) -> F64:
    p = np.asarray(points, np.float64)
    return np.column_stack([camera.fx * p[:, 0] / p[:, 2] + camera.cx, camera.fy * p[:, 1] / p[:, 2] + camera.cy])


def _at_frame_time(points: F64, frame: RGBDFrame) -> F64:
    """Keypoints' points where the camera was at the frame's time: a keypoint is where the colour image saw it,
    and a Kinect's colour image is taken apart from its depth image (the frame's time), by the recorded stamps;
    the frame's velocity (the motion model) carries the colour camera over the difference."""
    if frame.color_stamp is None or frame.velocity is None or frame.color_stamp == frame.timestamp:
        return points
    return transform_points(se3_from_vector(np.asarray(frame.velocity) * (frame.color_stamp - frame.timestamp)), points)


def _scale_levels(sizes: NDArray[np.float32] | None, n: int) -> NDArray[np.int8]:
    """Each keypoint's scale in half octaves above the frame's finest keypoints (5th percentile of the sizes): a
    keypoint found at a coarser scale is located less precisely in proportion (ORB-SLAM weighs by pyramid level)."""
    if sizes is None or not n:
        return np.zeros(n, np.int8)
    base = max(float(np.percentile(sizes, 5)), 1e-6)
    levels: NDArray[np.int8] = np.clip(np.round(2 * np.log2(np.maximum(sizes / base, 1.0))), 0, 12).astype(np.int8)
    return levels


def _distances(a: NDArray[Any], b: NDArray[Any], binary: bool) -> F64:
    """Row-wise descriptor distance, normalized as MAX_DISTANCE expects."""
    if binary:
        bits = np.unpackbits(np.bitwise_xor(a, b), axis=1).sum(axis=1)
        return np.asarray(bits / (8.0 * a.shape[1]), np.float64)
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    return np.asarray(np.linalg.norm(a64 - b64, axis=1) / np.maximum(np.linalg.norm(a64, axis=1), 1e-9))


class LandmarkMap:
    """The landmarks and their observations, as flat arrays (one row per landmark, one per observation). Used from
    the mapper's thread alone."""

    def __init__(self, settings: MappingSettings) -> None:
        self.settings = settings
        self.camera: CameraModel | None = None  # the keyframes' (from the first)
        self.ids = np.zeros(0, np.int64)  # each landmark's id for good (the map file's)
        self.anchor = np.zeros(0, np.int64)  # the keyframe that made each landmark
        self.p_anchor = np.zeros((0, 3))  # its position in that keyframe's camera frame
        self.desc: NDArray[Any] | None = None  # its newest descriptor ...
        self.desc_kf = np.zeros(0, np.int64)  # ... which is that keyframe's feature
        self.desc_kp = np.zeros(0, np.int64)
        self.binary = False
        self.n_visible = np.zeros(0, np.int64)
        self.n_found = np.zeros(0, np.int64)
        self.o_lm = np.zeros(0, np.int64)  # observations: landmark (row), keyframe, feature, undistorted pixel, depth
        self.o_kf = np.zeros(0, np.int64)
        self.o_kp = np.zeros(0, np.int64)
        self.o_uv = np.zeros((0, 2), np.float32)
        self.o_z = np.zeros(0, np.float32)
        self.o_scale = np.zeros(0, np.int8)  # the keypoint's scale level (BundleProblem.obs_level)
        self.culled = 0
        self.outliers = 0
        #: record what changes for ``changes()`` (a map file writes them)
        self.keep_changes = False
        self._changed = np.zeros(0, bool)  # per landmark
        self._kf_changed: set[int] = set()  # keyframes whose observations changed
        self._removed: list[I64] = []
        self._next_id = 0

    def __len__(self) -> int:
        return int(self.anchor.shape[0])

    @property
    def n_observations(self) -> int:
        return int(self.o_lm.shape[0])

    @property
    def nbytes(self) -> int:
        arrays = [getattr(self, f) for f in (*LANDMARK_FIELDS, *OBSERVATION_FIELDS)]
        return sum(a.nbytes for a in arrays) + (0 if self.desc is None else self.desc.nbytes)

    def positions(self, poses: dict[int, F64], index: I64 | None = None) -> F64:
        """World positions of the landmarks (``index``: of these) with the keyframe poses ``poses``."""
        idx = np.arange(len(self)) if index is None else index
        if not len(idx):
            return np.zeros((0, 3))
        T = self._stack(poses, self.anchor[idx])
        return np.asarray(np.einsum("nij,nj->ni", T[:, :3, :3], self.p_anchor[idx]) + T[:, :3, 3])

    @staticmethod
    def _stack(poses: dict[int, F64], kfs: I64) -> NDArray[np.float64]:
        ids, inverse = np.unique(kfs, return_inverse=True)
        return np.stack([poses[int(k)] for k in ids])[inverse]

    # -- a new keyframe ----------------------------------------------------------------------------------
    def add_keyframe(self, kf_id: int, features: Features, frame: RGBDFrame, poses: dict[int, F64],
                     search: set[int]) -> Association:
        """Match the keyframe's features to the landmarks that the keyframes in ``search`` see, projected with
        ``poses[kf_id]``; record the matches, make landmarks of the rest, cull the young ones found too seldom."""
        camera = self.camera = frame.camera
        # (a keyframe whose images were let go keeps its features' own points)
        lifted = lift_color_pixels(frame, features.keypoints_px) if frame.depth_m.size > 1 else features.points_cam
        valid = np.flatnonzero(np.isfinite(lifted[:, 2]))
        pts = _at_frame_time(lifted[valid].astype(np.float64), frame)
        valid, pts = valid[pts[:, 2] > 0], pts[pts[:, 2] > 0]
        uv = _pinhole(pts, camera) if len(pts) else np.zeros((0, 2))
        desc = features.descriptors[valid]
        if self.desc is None:
            self.desc, self.binary = np.zeros((0, desc.shape[1]), desc.dtype), features.binary
        lm, kp, visible = self._match(kf_id, uv, pts[:, 2], desc, poses, search)
        self.n_visible[visible] += 1
        self.n_found[lm] += 1
        self.desc[lm], self.desc_kf[lm], self.desc_kp[lm] = desc[kp], kf_id, valid[kp]
        self._changed[visible] = True
        fresh = np.setdiff1d(np.arange(len(valid)), kp)
        first, n = len(self), len(fresh)
        ones = np.ones(n, np.int64)
        self._extend(ids=self._next_id + np.arange(n), anchor=kf_id * ones, p_anchor=pts[fresh], desc_kf=kf_id * ones,
                     desc_kp=valid[fresh], n_visible=ones, n_found=ones, _changed=np.ones(n, bool))
        self.desc = np.concatenate([self.desc, desc[fresh]])
        self._next_id += n
        obs_kp = np.concatenate([kp, fresh])
        scale = _scale_levels(features.sizes[valid] if features.sizes is not None else None, len(valid))
        self._extend(o_lm=np.concatenate([lm, first + np.arange(n)]), o_kf=np.full(len(obs_kp), kf_id, np.int64),
                     o_kp=valid[obs_kp], o_uv=uv[obs_kp].astype(np.float32), o_z=pts[obs_kp, 2].astype(np.float32),
                     o_scale=scale[obs_kp])
        self._note_keyframes([kf_id])
        culled = self._cull(kf_id)
        return Association(len(visible), len(lm), len(fresh), culled)

    def _match(self, kf_id: int, uv: F64, z: F64, desc: NDArray[Any], poses: dict[int, F64],
               search: set[int]) -> tuple[I64, I64, I64]:
        """(landmark, keypoint) pairs matched, and the landmarks in view."""
        none = np.zeros(0, np.int64)
        if not len(self) or not len(uv) or self.camera is None:
            return none, none, none
        cam, s = self.camera, self.settings
        cand = np.unique(self.o_lm[np.isin(self.o_kf, np.fromiter(search, np.int64))])
        T = poses[kf_id]
        p = (self.positions(poses, cand) - T[:3, 3]) @ T[:3, :3]
        front = p[:, 2] > 0.05
        cand, p = cand[front], p[front]
        proj = _pinhole(p, cam) if len(p) else np.zeros((0, 2))
        inside = (proj[:, 0] >= 0) & (proj[:, 0] < cam.width) & (proj[:, 1] >= 0) & (proj[:, 1] < cam.height)
        cand, p, proj = cand[inside], p[inside], proj[inside]
        if not len(cand):
            return none, none, none
        k = min(CANDIDATES, len(uv))
        dist_px, nearest = cKDTree(uv).query(proj, k=k, distance_upper_bound=s.landmark_radius_px * cam.width / 640)
        nearest = nearest.reshape(len(cand), k)
        ok = np.isfinite(dist_px.reshape(len(cand), k))
        rows, cols = np.nonzero(ok)
        kp = nearest[rows, cols]
        assert self.desc is not None
        d = np.full((len(cand), k), np.inf)
        d[rows, cols] = _distances(self.desc[cand[rows]], desc[kp], self.binary)
        d[rows, cols] = np.where(np.abs(z[kp] - p[rows, 2]) <= DEPTH_GATE * p[rows, 2] + DEPTH_GATE_M, d[rows, cols], np.inf)
        order = np.argsort(d, axis=1)
        best = np.take_along_axis(d, order[:, :1], 1)[:, 0]
        second = np.take_along_axis(d, order[:, 1:2], 1)[:, 0] if k > 1 else np.full(len(cand), np.inf)
        good = (best <= MAX_DISTANCE[self.binary]) & (best < s.landmark_ratio * second)
        lm_rows = np.flatnonzero(good)
        kps = nearest[lm_rows, order[lm_rows, 0]]
        # one landmark per keypoint: the nearest in descriptor
        by_distance = np.argsort(best[lm_rows], kind="stable")
        _, first = np.unique(kps[by_distance], return_index=True)
        keep = by_distance[first]
        return cand[lm_rows[keep]], kps[keep].astype(np.int64), cand

    def _extend(self, **rows: NDArray[Any]) -> None:
        for name, new in rows.items():
            setattr(self, name, np.concatenate([getattr(self, name), new]))

    def _note_keyframes(self, kfs: Any) -> None:
        if self.keep_changes:
            self._kf_changed.update(int(k) for k in np.unique(np.asarray(kfs, np.int64)))

    def _cull(self, kf_id: int) -> int:
        """Drop the young landmarks found in too few of the keyframes they were in view of, and those not seen
        again CULL_AFTER keyframes after their own."""
        age = kf_id - self.anchor
        n_obs = np.bincount(self.o_lm, minlength=len(self))
        young = (age > 0) & (age < YOUNG)
        bad = young & (self.n_found < self.settings.landmark_min_found * self.n_visible)
        bad |= (age >= CULL_AFTER) & (n_obs < 2)
        self._remove(bad)
        return int(bad.sum())

    def _remove(self, bad: NDArray[np.bool_]) -> None:
        if not bad.any():
            return
        self.culled += int(bad.sum())
        keep = ~bad
        if self.keep_changes:
            self._removed.append(self.ids[bad])
        assert self.desc is not None
        self.desc = self.desc[keep]
        for name in (*LANDMARK_FIELDS, "_changed"):
            setattr(self, name, getattr(self, name)[keep])
        o_keep = keep[self.o_lm]
        self._note_keyframes(self.o_kf[~o_keep])
        self._keep_observations(o_keep)
        self.o_lm = (np.cumsum(keep) - 1)[self.o_lm]

    def _keep_observations(self, keep: NDArray[np.bool_]) -> None:
        for name in OBSERVATION_FIELDS:
            setattr(self, name, getattr(self, name)[keep])

    # -- bundle adjustment -------------------------------------------------------------------------------
    def covisible(self, kf_id: int, n: int) -> list[int]:
        """Up to ``n`` other keyframes sharing the most landmarks with ``kf_id`` (at least MIN_SHARED)."""
        mine = np.unique(self.o_lm[self.o_kf == kf_id])
        others = self.o_kf[np.isin(self.o_lm, mine) & (self.o_kf != kf_id)]
        if not len(others):
            return []
        kfs, counts = np.unique(others, return_counts=True)
        order = np.argsort(-counts, kind="stable")
        return [int(k) for k in kfs[order][:n] if counts[np.searchsorted(kfs, k)] >= MIN_SHARED]

    def problem(self, poses: dict[int, F64], adjust: set[int], fixed: set[int],
                edges: list[tuple[int, int, F64, F64, str]]) -> LandmarkProblem | None:
        """The problem over the keyframes ``adjust`` (the others that see their landmarks held fixed, and
        ``fixed`` too): their landmarks, every observation of those, and the ``edges`` between its keyframes."""
        if self.camera is None or not len(self):
            return None
        landmarks = np.unique(self.o_lm[np.isin(self.o_kf, np.fromiter(adjust, np.int64))])
        obs = np.flatnonzero(np.isin(self.o_lm, landmarks))
        if not len(obs):
            return None
        kfs = {int(k) for k in np.unique(self.o_kf[obs])} | adjust
        hold = frozenset((kfs - adjust) | (fixed & kfs)) or frozenset({min(kfs)})  # at least the gauge
        problem = BundleProblem(
            camera=self.camera, poses={k: poses[k] for k in sorted(kfs)}, fixed=hold,
            points=self.positions(poses, landmarks), obs_point=np.searchsorted(landmarks, self.o_lm[obs]),
            obs_kf=self.o_kf[obs], obs_uv=self.o_uv[obs].astype(np.float64),
            obs_depth=self.o_z[obs].astype(np.float64), obs_level=self.o_scale[obs],
            edges=tuple(e for e in edges if e[0] in kfs and e[1] in kfs),
        )
        return LandmarkProblem(problem, landmarks, obs)

    def apply(self, lp: LandmarkProblem, solution: BundleSolution, poses: dict[int, F64]) -> None:
        """Take the adjusted landmark positions (in their anchors' adjusted frames, ``poses`` for an anchor the
        problem did not hold) and drop the observations the solution rejects."""
        anchors = self.anchor[lp.landmarks]
        frames = {**poses, **solution.poses}
        T = self._stack(frames, anchors)
        self.p_anchor[lp.landmarks] = np.einsum("nji,nj->ni", T[:, :3, :3], solution.points - T[:, :3, 3])
        self._changed[lp.landmarks] = True
        bad = lp.observations[~solution.inliers]
        if len(bad):
            self.outliers += len(bad)
            self._note_keyframes(self.o_kf[bad])
            keep = np.ones(self.n_observations, bool)
            keep[bad] = False
            self._keep_observations(keep)

    # -- a map file --------------------------------------------------------------------------------------
    def load(self, rows: LandmarkRows, features: dict[int, Features], camera: CameraModel) -> None:
        """A saved map's landmarks (before any keyframe of the run), their descriptors taken from the saved keyframes'
        ``features``; a row that names a feature those do not have raises ValueError."""
        assert not len(self), "landmarks are loaded into an empty map"
        if not len(rows):
            return
        order = np.argsort(rows.ids)
        ids = rows.ids[order]
        rows_of = np.searchsorted(ids, rows.o_lm)
        if np.any(rows_of >= len(ids)) or not np.array_equal(ids[np.minimum(rows_of, len(ids) - 1)], rows.o_lm):
            raise ValueError("an observation names a landmark that is not in the map")
        for name in LANDMARK_FIELDS:
            setattr(self, name, getattr(rows, name)[order])
        for name in OBSERVATION_FIELDS:
            setattr(self, name, getattr(rows, name))
        self.o_lm = rows_of.astype(np.int64)
        self.desc = None
        for k in np.unique(self.desc_kf):  # (a keyframe at a time)
            f = features.get(int(k))
            which = np.flatnonzero(self.desc_kf == k)
            if f is None or self.desc_kp[which].max() >= len(f):
                raise ValueError(f"a landmark's descriptor names a feature keyframe {k} does not have")
            if self.desc is None:
                self.desc, self.binary = np.zeros((len(ids), f.descriptors.shape[1]), f.descriptors.dtype), f.binary
            self.desc[which] = f.descriptors[self.desc_kp[which]]
        self.camera, self._next_id = camera, int(ids[-1]) + 1
        self._changed = np.zeros(len(ids), bool)

    def changes(self) -> LandmarkChanges:
        """What changed since the last call (``keep_changes``): the landmarks made or changed, the observations of
        the keyframes whose observations changed, the ids of the landmarks culled."""
        kfs = np.array(sorted(self._kf_changed), np.int64)
        rows = self._rows(np.flatnonzero(self._changed), np.flatnonzero(np.isin(self.o_kf, kfs)))
        removed = np.concatenate(self._removed) if self._removed else np.zeros(0, np.int64)
        self._changed[:], self._kf_changed, self._removed = False, set(), []
        return LandmarkChanges(rows, kfs, removed)

    def _rows(self, landmarks: I64, observations: I64) -> LandmarkRows:
        lm = {name: getattr(self, name)[landmarks] for name in LANDMARK_FIELDS}
        obs = {name: getattr(self, name)[observations] for name in OBSERVATION_FIELDS}
        obs["o_lm"] = self.ids[obs["o_lm"]]
        return LandmarkRows(**lm, **obs)


@dataclass(frozen=True, eq=False)
class LandmarkProblem:
    """A bundle problem and where its landmarks and observations are in the map (for ``LandmarkMap.apply``)."""

    problem: BundleProblem
    landmarks: I64
    observations: I64
