"""A procedural indoor scene that slamkit renders itself, with exact ground truth.

A room (textured walls, floor, ceiling) with furniture-like boxes is ray cast for every pixel at once
(numpy, no per-pixel loop). Depth gets the Kinect v1 axial noise model (Nguyen et al. 2012), missing
readings at depth edges, at grazing angles and outside the range limits. Colour is texture-mapped from a
seeded procedural atlas rich enough for SIFT. The same seed renders the same frames, bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial.transform import Rotation

from slamkit.plugin import CameraModel, PluginConfig, PluginRegistry, RGBDFrame, Source, StampedPose, hookimpl, kinect_sigma_z
from slamkit.plugin.sources import pixel_rays

TEXELS_PER_M = 150.0
ATLAS = 2048


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class Scene:
    """A room [0, size] (world z up) with boxes inside; all geometry in metres."""

    size: tuple[float, float, float]
    boxes: tuple[Box, ...]
    seed: int

    @staticmethod
    def room(seed: int = 0, size: tuple[float, float, float] = (6.0, 5.0, 2.8), per_wall: int = 5) -> Scene:
        """Furniture along every wall: cabinets on the floor and shelves on the wall, so that every view
        has surfaces facing several directions (a bare wall alone leaves ICP sliding)."""
        rng = np.random.default_rng(seed)
        sx, sy, _ = size
        boxes = []
        for side in range(4):
            length = sx if side in (0, 2) else sy
            slots = (np.arange(per_wall) + rng.uniform(0.2, 0.8, per_wall)) / per_wall
            for k, along in enumerate(slots):
                shelf = k % 2 == 1
                w = rng.uniform(0.35, 0.9)
                if shelf:  # mounted on the wall at head height
                    d, h = rng.uniform(0.18, 0.35), rng.uniform(0.08, 0.5)
                    zc = rng.uniform(0.9, 2.0)
                    gap = 0.0
                else:  # standing on the floor
                    d, h = rng.uniform(0.3, 0.7), rng.uniform(0.4, 1.6)
                    zc = h / 2
                    gap = rng.uniform(0.0, 0.4)
                off = d / 2 + gap
                a = along * length
                c = {0: (a, off, zc), 1: (sx - off, a, zc), 2: (a, sy - off, zc), 3: (off, a, zc)}[side]
                yaw = (0.0 if side in (0, 2) else np.pi / 2) + (0.0 if shelf else rng.uniform(-0.35, 0.35))
                boxes.append(Box(c, (w / 2, d / 2, h / 2), float(yaw)))
        return Scene(size, tuple(boxes), seed)

    @staticmethod
    def desk(seed: int = 0, clutter: int = 16) -> Scene:
        """The room, with a desk in its middle cluttered with small objects (a few centimetres to 25 cm): close-range
        views with much occlusion, as a hand-held camera sees an office desk."""
        room = Scene.room(seed)
        rng = np.random.default_rng(seed + 7)
        cx, cy = room.size[0] / 2, room.size[1] / 2
        top = 0.74
        boxes = [Box((cx, cy, top / 2), (0.6, 0.4, top / 2))]
        for _ in range(clutter):
            w, d, h = rng.uniform(0.03, 0.15), rng.uniform(0.03, 0.15), rng.uniform(0.03, 0.25)
            x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.3, 0.3)
            boxes.append(Box((float(x), float(y), top + h / 2), (w / 2, d / 2, h / 2), float(rng.uniform(0, np.pi))))
        return Scene(room.size, (*room.boxes, *boxes), seed)


def _desk_path(frame: NDArray[np.float64], n: int, fps: float, scene: Scene, radius: float, rotation_deg: float,
               turns: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Around the desk and back to the start, looking at it from about 0.7-1.1 m, at a speed that varies (from
    0.15 to 1.85 times its mean) with a hand's shake on top: (positions, camera-to-world rotations)."""
    u = frame / max(n - 1, 1)
    # progress along the circle: uneven (0 and 1 at the ends), so the camera dwells and rushes
    progress = u + 0.85 * np.sin(6 * np.pi * u) / (6 * np.pi)  # speed 0.15 to 1.85 times its mean
    phase = 2 * np.pi * turns * progress
    cx, cy = scene.size[0] / 2, scene.size[1] / 2
    r = radius * (1 + 0.2 * np.sin(2 * np.pi * 2 * u))
    pos = np.stack([cx + r * np.cos(phase), cy + r * np.sin(phase), 1.25 + 0.1 * np.sin(2 * np.pi * 4 * u)], 1)
    t = frame / fps
    shake = np.radians(rotation_deg) * 0.06 * np.stack(
        [np.sin(2 * np.pi * 1.7 * t), np.sin(2 * np.pi * 2.3 * t + 1.0), np.sin(2 * np.pi * 1.1 * t + 2.0)], 1)
    target = np.array([cx, cy, 0.8]) + 0.15 * np.stack([np.sin(2 * np.pi * 1.3 * u), np.cos(2 * np.pi * 0.9 * u),
                                                          np.zeros_like(u)], 1)
    fwd = target - pos
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(fwd, right)
    R0 = np.stack([right, down, fwd], axis=2)
    return pos, R0 @ Rotation.from_rotvec(shake).as_matrix()


@lru_cache(maxsize=4)
def texture_atlas(seed: int) -> NDArray[np.uint8]:
    """A seeded ATLAS x ATLAS BGR texture: colour noise at several scales plus thousands of shapes."""
    rng = np.random.default_rng(seed + 7919)
    img = np.zeros((ATLAS, ATLAS, 3), np.float32)
    for cells, amp in ((8, 90.0), (48, 50.0), (256, 25.0)):
        noise = rng.uniform(-1, 1, (cells, cells, 3)).astype(np.float32)
        img += amp * cv2.resize(noise, (ATLAS, ATLAS), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img + 128.0, 0, 255).astype(np.uint8)
    n = 24000
    centers = rng.integers(0, ATLAS, (n, 2))
    sizes = np.minimum(rng.geometric(0.15, n) + 2, 40)
    colors = rng.integers(0, 256, (n, 3))
    kinds = rng.integers(0, 3, n)
    for (x, y), s, col, kind in zip(centers, sizes, colors, kinds):  # texture is built once per seed
        c = tuple(int(v) for v in col)
        if kind == 0:
            cv2.circle(img, (int(x), int(y)), int(s), c, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (int(x), int(y)), (int(x + s * 1.5), int(y + s)), c, -1, cv2.LINE_AA)
        else:
            cv2.line(img, (int(x), int(y)), (int(x + s * 2), int(y + s)), c, max(2, int(s) // 6), cv2.LINE_AA)
    atlas = np.asarray(cv2.GaussianBlur(img, (0, 0), 1.0), np.uint8)
    atlas.setflags(write=False)
    return atlas


def _face_uv(p: NDArray[np.float64], axis: NDArray[np.intp]) -> NDArray[np.float64]:
    """Surface coordinates (metres) on a face: the two coordinates other than the face's axis."""
    first = np.where(axis == 0, p[:, 1], p[:, 0])
    second = np.where(axis == 2, p[:, 1], p[:, 2])
    return np.stack([first, second], axis=1)


def _room_hits(o: NDArray[np.float64], d: NDArray[np.float64], size: NDArray[np.float64]) -> tuple[Any, Any]:
    """Distance and axis of the wall each ray meets from inside the room box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.where(d > 0, size, 0.0) - o) / d
    t[~(t > 0)] = np.inf
    axis = np.argmin(t, axis=1)
    return t[np.arange(len(t)), axis], axis


def _box_hits(o: NDArray[np.float64], d_local: NDArray[np.float64], box: Box) -> tuple[Any, Any]:
    """Entry distance into an oriented box (inf where missed) and the axis of the entry face.

    Slab test, one contiguous column per axis (row-wise reductions over Nx3 arrays are several times slower).
    ``o`` is one origin (3,) or one per ray (Nx3).
    """
    ol = o - np.asarray(box.center)
    t_enter = np.full(len(d_local), -np.inf)
    t_exit = np.full(len(d_local), np.inf)
    axis = np.zeros(len(d_local), np.intp)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            inv = 1.0 / np.ascontiguousarray(d_local[:, a])
            t1 = (-box.half[a] - ol[..., a]) * inv
            t2 = (box.half[a] - ol[..., a]) * inv
            near = np.minimum(t1, t2)
            np.minimum(t_exit, np.maximum(t1, t2), out=t_exit)
            later = near > t_enter
            axis[later] = a
            np.maximum(t_enter, near, out=t_enter)
    hit = (t_enter <= t_exit) & (t_enter > 1e-6)
    return np.where(hit, t_enter, np.inf), axis


class Renderer:
    """Ray casts a ``Scene`` for a camera; ``render(T_world_cam)`` returns colour, clean depth, normals."""

    def __init__(self, scene: Scene, camera: CameraModel) -> None:
        self.scene = scene
        self.camera = camera
        rays = pixel_rays(camera).reshape(-1, 2).astype(np.float64)
        self._rays_cam = np.concatenate([rays, np.ones((len(rays), 1))], axis=1)  # z = 1: t is depth
        self._atlas = texture_atlas(scene.seed)
        frng = np.random.default_rng(scene.seed + 31)
        n_faces = 6 + 6 * len(scene.boxes)
        self._face_offset = frng.uniform(0, ATLAS, (n_faces, 2))
        self._face_tint = frng.uniform(0.7, 1.05, (n_faces, 3))
        self._light = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])

    def render(self, T_world_cam: NDArray[np.float64]) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.float64]]:
        """Colour (BGR), clean depth (metres along the optical axis) and |cos| of the incidence angle.

        ``T_world_cam``: one pose (4x4), or one per image row (Hx4x4: a rolling shutter)."""
        cam = self.camera
        if T_world_cam.ndim == 3:
            rays = self._rays_cam.reshape(cam.height, cam.width, 3)
            d = np.einsum("hij,hwj->hwi", T_world_cam[:, :3, :3], rays).reshape(-1, 3)
            o = np.repeat(T_world_cam[:, :3, 3], cam.width, axis=0)
        else:
            R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
            d = self._rays_cam @ R.T
        n = len(d)
        t, axis = _room_hits(o, d, np.asarray(self.scene.size))
        owner = np.full(n, -1)  # -1 room, else box index
        box_frames = []
        for b, box in enumerate(self.scene.boxes):
            Rb = Rotation.from_euler("z", box.yaw).as_matrix()
            o_local = o @ Rb  # box frame: rotate the rays, not the box
            tb, ab = _box_hits(o_local, d @ Rb, Box(tuple(np.asarray(box.center) @ Rb), box.half))
            closer = tb < t
            t[closer], axis[closer], owner[closer] = tb[closer], ab[closer], b
            box_frames.append((Rb, np.asarray(box.center) @ Rb))
        hit = o + t[:, None] * d
        normal = np.zeros((n, 3))
        face = np.empty(n, np.intp)
        uv = np.empty((n, 2))
        room = owner < 0
        sign = -np.sign(d[np.arange(n), axis])
        normal[room, axis[room]] = sign[room]
        face[room] = axis[room] * 2 + (sign[room] < 0)
        uv[room] = _face_uv(hit[room], axis[room])
        for b, (Rb, _c) in enumerate(box_frames):
            m = np.flatnonzero(owner == b)
            if m.size == 0:
                continue
            local_p = hit[m] @ Rb
            local_d = d[m] @ Rb
            ab = axis[m]
            s = -np.sign(local_d[np.arange(m.size), ab])
            nl = np.zeros((m.size, 3))
            nl[np.arange(m.size), ab] = s
            normal[m] = nl @ Rb.T
            face[m] = 6 + 6 * b + ab * 2 + (s < 0)
            uv[m] = _face_uv(local_p, ab)
        tex = uv * TEXELS_PER_M + self._face_offset[face]
        maps = tex.reshape(cam.height, cam.width, 2).astype(np.float32)
        color = cv2.remap(self._atlas, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        shade = 0.6 + 0.4 * np.abs(normal @ self._light)
        gain = (shade[:, None] * self._face_tint[face]).reshape(cam.height, cam.width, 3)
        color = np.clip(color * gain, 0, 255).astype(np.uint8)
        depth = t.reshape(cam.height, cam.width).astype(np.float32)
        cos = np.abs(np.einsum("ij,ij->i", normal, d)) / np.linalg.norm(d, axis=1)
        return color, depth, cos.reshape(cam.height, cam.width)


def kinect_depth(
    depth: NDArray[np.float32],
    cos_incidence: NDArray[np.float64],
    rng: np.random.Generator,
    min_range: float,
    max_range: float,
    noise: bool = True,
) -> NDArray[np.float32]:
    """Kinect-like measurement of a clean depth image: axial noise, edge/grazing/range dropouts, 1 mm steps."""
    z = depth.astype(np.float64)
    if noise:
        z = z + rng.standard_normal(z.shape) * kinect_sigma_z(z)
    # depth discontinuities: the sensor returns nothing on the boundary between near and far surfaces
    dz = np.zeros_like(depth)
    dz[:, 1:] = np.maximum(dz[:, 1:], np.abs(np.diff(depth, axis=1)))
    dz[1:, :] = np.maximum(dz[1:, :], np.abs(np.diff(depth, axis=0)))
    edge = dz > 0.04 * depth
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    invalid = edge | (cos_incidence < 0.15) | (z < min_range) | (z > max_range) | ~np.isfinite(z)
    if noise:
        invalid |= rng.random(z.shape) < 0.005
    z = np.round(z * 1000.0) / 1000.0
    z[invalid] = 0.0
    return z.astype(np.float32)


def camera_path(
    kind: str, n: int, fps: float, scene: Scene, translation_m: float, rotation_deg: float, speed: float,
    turns: float = 1.0, at: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Camera-to-world poses along a smooth path inside the scene's free middle for a recording of n frames:
    at its frames, or at the (fractional) frame numbers ``at``."""
    sx, sy, _ = scene.size
    frame = np.arange(n, dtype=np.float64) if at is None else np.asarray(at, np.float64)
    t = frame / fps * speed
    center = np.array([sx / 2, sy / 2, 1.3])
    if kind == "desk":
        out = np.tile(np.eye(4), (len(frame), 1, 1))
        out[:, :3, 3], out[:, :3, :3] = _desk_path(frame, n, fps, scene, 0.5 + translation_m, rotation_deg, turns)
        return out
    if kind == "loop":
        # a closed circle, looking outwards, one full turn: the start view returns at the end
        phase = 2 * np.pi * turns * frame / max(n - 1, 1)
        radius = translation_m
        pos = center + np.stack([radius * np.cos(phase), radius * np.sin(phase), 0.05 * np.sin(2 * phase)], 1)
        yaw = phase
        pitch = -0.25 + np.radians(rotation_deg) * 0.3 * np.sin(3 * phase)  # slightly down: floor in view
        roll = np.radians(rotation_deg) * 0.2 * np.sin(2 * phase)
    else:  # sweep: hand-held motion facing a wall (about 2 m away), translation and rotation on all axes
        a, r = translation_m, np.radians(rotation_deg)
        center = center - [0.0, 0.5, 0.1]
        pos = center + np.stack(
            [0.5 * a * np.sin(2 * np.pi * 0.11 * t) - 0.6, a * np.sin(2 * np.pi * 0.07 * t),
             0.4 * a * np.sin(2 * np.pi * 0.13 * t + 1.0)], 1
        )
        yaw = -np.pi / 2 + r * np.sin(2 * np.pi * 0.09 * t)
        pitch = -0.3 + 0.5 * r * np.sin(2 * np.pi * 0.12 * t + 0.5)  # looking down: floor, wall and furniture
        roll = 0.4 * r * np.sin(2 * np.pi * 0.1 * t + 2.0)
    zero = np.zeros_like(yaw)
    right = np.stack([np.sin(yaw), -np.cos(yaw), zero], 1)
    down = np.broadcast_to([0.0, 0.0, -1.0], right.shape)
    fwd = np.stack([np.cos(yaw), np.sin(yaw), zero], 1)
    R0 = np.stack([right, down, fwd], axis=2)  # columns: the camera's axes in the world
    out = np.tile(np.eye(4), (len(frame), 1, 1))
    out[:, :3, :3] = R0 @ Rotation.from_euler("xz", np.stack([pitch, roll], 1)).as_matrix()
    out[:, :3, 3] = pos
    return out


#: images averaged over a colour exposure (SyntheticConfig.exposure_s)
EXPOSURE_SAMPLES = 5


class SyntheticConfig(PluginConfig):
    n_frames: int = Field(60, ge=1, description="number of frames")
    fps: float = Field(30.0, gt=0, description="frame rate of the recording (s between stamps)")
    width: int = Field(640, ge=32, description="image width (pixels)")
    height: int = Field(480, ge=24, description="image height (pixels)")
    fx: float = Field(525.0, gt=0, description="focal length at 640 pixels wide (scaled with width)")
    fy: float = Field(525.0, gt=0, description="focal length at 480 pixels high (scaled with height)")
    path: Literal["sweep", "loop", "desk"] = Field("sweep", description="camera path: hand-held sweep, closed loop, "
                                                   "or around a cluttered desk and back to the start (the scene "
                                                   "gets the desk)")
    translation_m: float = Field(0.4, ge=0, description="translation amplitude (sweep) or loop radius")
    rotation_deg: float = Field(15.0, ge=0, description="rotation amplitude")
    turns: float = Field(1.0, gt=0, description="loop path: number of turns (above 1 revisits the start)")
    speed: float = Field(1.0, gt=0, description="time scale of the sweep motion")
    noise: bool = Field(True, description="Kinect depth noise, dropouts and colour noise")
    min_range_m: float = Field(0.5, ge=0, description="nearer surfaces give no depth reading (metres)")
    max_range_m: float = Field(4.5, gt=0, description="farther surfaces give no depth reading (metres)")
    seed: int = Field(0, description="scene layout, textures and noise")
    start_time: float = Field(1000.0, description="timestamp of the first frame (s)")
    depth_latency_s: float = Field(
        0.0, ge=-0.1, le=0.1, description="render each depth image this long before its colour image, with the "
        "same stamp (a Kinect's unsynchronized streams)"
    )
    depth_readout_s: float = Field(
        0.0, ge=0, le=0.1, description="render depth with a rolling shutter read top to bottom over this time, "
        "centred on the frame's time (a Kinect's: about 1/30 s); the camera reports it, for the pipeline to undo"
    )
    exposure_s: float = Field(
        0.0, ge=0, le=0.1, description="colour exposure centred on the frame's time: a moving camera's image blurs "
        "along the motion as a real one's does (0: sharp)"
    )


class SyntheticSource(Source[SyntheticConfig]):
    """Procedural textured room rendered by ray casting, Kinect-like depth noise, exact ground truth."""

    name = "synthetic"

    def __init__(self, config: SyntheticConfig | None = None) -> None:
        super().__init__(config)
        c = self.config
        self.camera = CameraModel(c.width, c.height, c.fx * c.width / 640, c.fy * c.height / 480,
                                  (c.width - 1) / 2, (c.height - 1) / 2, (), 5000.0, c.depth_readout_s)
        self.scene = Scene.desk(c.seed) if c.path == "desk" else Scene.room(c.seed)
        self.depth_latency_s, self.depth_latency_given = c.depth_latency_s, True  # (rendered so)
        self.poses = self._path()
        self.stamps = c.start_time + np.arange(c.n_frames) / c.fps
        self._renderer: Renderer | None = None

    def __len__(self) -> int:
        return len(self.poses)

    def _path(self, at: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        c = self.config
        return camera_path(c.path, c.n_frames, c.fps, self.scene, c.translation_m, c.rotation_deg, c.speed, c.turns, at)

    def depth_pose(self, index: int) -> NDArray[np.float64]:
        """Where the depth image of frame ``index`` is taken from: ``depth_latency_s`` before the frame's time,
        one pose (4x4), or one pose per row (Hx4x4) when read with a rolling shutter."""
        c = self.config
        if not c.depth_readout_s:
            pose: NDArray[np.float64] = self._path(at=np.array([index - c.depth_latency_s * c.fps]))[0]
            return pose
        tau = ((np.arange(c.height) + 0.5) / c.height - 0.5) * c.depth_readout_s - c.depth_latency_s
        return self._path(at=index + tau * c.fps)

    def render(self, index: int) -> RGBDFrame:
        c = self.config
        if self._renderer is None:
            self._renderer = Renderer(self.scene, self.camera)
        color, depth, cos = self._renderer.render(self.poses[index])
        if c.exposure_s:
            color = self._exposed(index, color, depth)
        if c.depth_readout_s or c.depth_latency_s:
            _, depth, cos = self._renderer.render(self.depth_pose(index))
        rng = np.random.default_rng([c.seed, index])
        depth = kinect_depth(depth, cos, rng, c.min_range_m, c.max_range_m, c.noise)
        if c.noise:
            color = np.clip(color + rng.normal(0, 2.0, color.shape), 0, 255).astype(np.uint8)
        stamp = float(self.stamps[index])
        return RGBDFrame(index, stamp, color, depth, self.camera, {"synthetic": True}, stamp, stamp)

    def _exposed(self, index: int, color: NDArray[np.uint8], depth: NDArray[np.float32]) -> NDArray[np.uint8]:
        """The colour image over the exposure: the mean of the image moved, pixel by pixel, to where the camera's
        motion carries each surface point at evenly spread times within it (the flow the clean depth gives)."""
        c, cam = self.config, self.camera
        rays = pixel_rays(cam).astype(np.float64)
        z = np.where(depth > 0, depth, np.median(depth[depth > 0]) if (depth > 0).any() else 1.0).astype(np.float64)
        points = np.dstack([rays * z[..., None], z])
        u0, v0 = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
        tau = ((np.arange(EXPOSURE_SAMPLES) + 0.5) / EXPOSURE_SAMPLES - 0.5) * c.exposure_s
        T0 = self.poses[index]
        acc = np.zeros(color.shape)
        for T in self._path(at=index + tau * c.fps):
            D = np.linalg.inv(T) @ T0
            q = points @ D[:3, :3].T + D[:3, 3]
            u = cam.fx * q[..., 0] / q[..., 2] + cam.cx
            v = cam.fy * q[..., 1] / q[..., 2] + cam.cy
            mx, my = (2 * u0 - u).astype(np.float32), (2 * v0 - v).astype(np.float32)  # where the flow comes from
            acc += cv2.remap(color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return np.round(acc / EXPOSURE_SAMPLES).astype(np.uint8)

    def frames(self) -> Iterator[RGBDFrame]:
        for i in range(len(self.poses)):
            yield self.render(i)

    def ground_truth(self) -> list[StampedPose]:
        return [StampedPose(float(t), T) for t, T in zip(self.stamps, self.poses)]


@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(SyntheticSource)
