"""What ``slamkit map`` does with a saved map file: say what it holds, and export it as files other tools read."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from ..contract.config import ResolvedConfig
from ..contract.kinds import call_plugin
from ..contract.stages import Backend, PlaceRecognizer, SurfaceFusion
from ..core.errors import ConfigError, MapError, OutputError
from ..core.geometry import se3_inverse, transform_points, voxel_keys
from ..core.projection import frame_points
from ..core.sensor import apply_depth_model
from ..core.text import load_yaml
from ..core.types import StampedPose
from ..frontend.registrar import Registrar
from ..io.files import replacing, write_floorplan, write_mesh_ply, write_ply
from ..io.mapfile import MapFile, MapInfo, SavedEdge
from ..io.trajectory import TrajectoryWriter
from ..mapping.floorplan import Ray, find_floor, render_floorplan
from ..mapping.mapper import Mapper
from ..mapping.surface import canonical
from ..mapping.voxel_map import VoxelMap
from ..session.maps import load_keyframes

__all__ = ["Map", "MapExport", "MergeResult", "export_map", "merge_maps", "saved_surface"]

F64 = NDArray[np.float64]
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapExport:
    """What ``export`` wrote: one trajectory per session, the whole map, the floor plan (None: no points), the mesh
    (None: no surface stage, or an empty mesh)."""

    trajectories: dict[int, Path]
    map_ply: Path | None
    floorplan: Path | None
    points: int
    mesh_ply: Path | None = None
    triangles: int = 0

    def lines(self) -> list[str]:
        out = [f"session {s}: {p}" for s, p in self.trajectories.items()]
        out.append(f"map: {self.map_ply} ({self.points} points)" if self.map_ply else "map: no points")
        if self.mesh_ply is not None:
            out.append(f"mesh: {self.mesh_ply} ({self.triangles} triangles)")
        if self.floorplan is not None:
            out.append(f"floor plan: {self.floorplan} (+ .json, and .pgm/.yaml for ROS map_server)")
        return out


class Map:
    """A saved map file, opened read only: ``Map.open("desk.map").info().lines()``."""

    def __init__(self, file: MapFile) -> None:
        self.file = file

    @classmethod
    def open(cls, path: str | Path) -> Map:
        return cls(MapFile.open(path, readonly=True))

    def info(self) -> MapInfo:
        return self.file.info()

    def trajectory(self, session: int) -> list[StampedPose]:
        """Every tracked frame of ``session`` in the map's frame, at its keyframe's saved pose."""
        return [StampedPose(t, T) for t, T in self.file.trajectory(session)]

    def export(self, out: str | Path, surface: SurfaceFusion[Any] | None = None) -> MapExport:
        return export_map(self.file, Path(out), surface)

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> Map:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _section(config_yaml: str, name: str) -> dict[str, Any]:
    """A section of a session's stored config ({} where it has none or cannot be read)."""
    try:
        data = load_yaml(config_yaml) or {}  # (a map file is input: bounded as every YAML slamkit reads)
    except yaml.YAMLError:
        data = {}
    section = data.get(name) if isinstance(data, dict) else None
    return section if isinstance(section, dict) else {}


def saved_surface(file: MapFile) -> dict[str, Any]:
    """The ``surface`` section of the config that made the map's first session ({} where it had none)."""
    sessions = file.sessions()
    return _section(sessions[0].config, "surface") if sessions else {}


def export_map(file: MapFile, out: Path, surface: SurfaceFusion[Any] | None = None) -> MapExport:
    """``trajectory_session{N}.txt`` (TUM, the map's frame) per session, ``map.ply`` of every keyframe fused at its
    saved pose, and the floor plan of all sessions, into ``out``; the voxel and cell sizes are the first session's.
    With a ``surface`` stage, ``mesh.ply``: every session's keyframes fused by it at their saved poses."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out} cannot be made ({exc.strerror or exc}); choose another -o") from None
    sessions = file.sessions()
    settings = _section(sessions[0].config, "mapping") if sessions else {}
    voxel = float(settings.get("map_voxel_m", 0.01))
    max_depth = float(settings.get("map_max_depth_m", 4.0))
    cell = float(settings.get("floorplan_cell_m", 0.05))
    trajectories: dict[int, Path] = {}
    cams: list[F64] = []
    for s in sessions:
        traj = file.trajectory(s.id)
        cams += [T for _, T in traj]
        path = out / f"trajectory_session{s.id}.txt"
        with replacing(path) as tmp, TrajectoryWriter(tmp) as w:
            for t, T in traj:
                w.write(t, T)
        trajectories[s.id] = path
    cameras = {s.id: s.camera for s in sessions}
    vmap = VoxelMap(voxel)
    rays: list[Ray] = []
    for kf in file.keyframes():
        frame = apply_depth_model(replace(kf.frame(cameras[kf.session]), velocity=kf.velocity))
        pts, idx = frame_points(frame, 2, 0.0, max_depth)
        keep = np.unique(voxel_keys(pts, voxel), return_index=True)[1]
        vmap.add(transform_points(kf.T_map_kf, pts[keep]), frame.color.reshape(-1, 3)[idx[keep]])
        rays.append((kf.T_map_kf, pts[keep]))
        if surface is not None:
            call_plugin(surface, "integrate", frame, kf.T_map_kf)
    mesh_ply, triangles = None, 0
    if surface is not None:
        mesh = canonical(call_plugin(surface, "mesh"))
        if len(mesh):
            mesh_ply, triangles = out / "mesh.ply", len(mesh)
            write_mesh_ply(mesh_ply, mesh.vertices, mesh.triangles, mesh.colors_bgr)
    map_ply = plan_png = None
    if len(vmap):
        map_ply = out / "map.ply"
        write_ply(map_ply, vmap.points, vmap.colors_bgr)
        if not cams:  # a map killed before any frame was committed: the keyframes' own poses
            cams = [T for _, _, T in file.poses()]
        cam_T = np.array(cams)
        floor = find_floor(vmap.points, cam_T)
        write_floorplan(out, render_floorplan(vmap.points, cam_T[:, :3, 3], floor, cell, rays))
        plan_png = out / "floorplan.png"
    return MapExport(trajectories, map_ply, plan_png, len(vmap), mesh_ply, triangles)


@dataclass(frozen=True)
class MergeResult:
    """``slamkit map merge``: the file written, B's keyframes placed in A's frame (and those left apart), the
    verified links found between the two maps and the candidates tried."""

    path: Path
    keyframes_a: int
    keyframes_b: int
    placed: int
    links: list[dict[str, Any]]
    tried: int

    def lines(self) -> list[str]:
        apart = self.keyframes_b - self.placed
        return [f"{self.path}: {self.keyframes_a} keyframes of A and {self.keyframes_b} of B; {len(self.links)} "
                f"verified link(s) between them ({self.tried} candidates tried); {self.placed} of B's keyframes placed "
                "in A's frame" + (f", {apart} left apart (nothing linked their segment)" if apart else "")]


def merge_maps(a: Path, b: Path, out: Path, config: ResolvedConfig) -> MergeResult:
    """Map B placed into map A's frame where place recognition links them, written to ``out`` (A's sessions, then
    B's); refused where nothing links them. A's keyframes are held where A has them; B's keep their shape (their
    own edges) and are moved as a whole by the verified loop closures between the two, in the pose graph."""
    if out.exists():
        raise OutputError(f"{out} exists already; choose another -o")
    registrar = Registrar.from_config(config)
    place = config.build("loop_closure", PlaceRecognizer)
    backend = config.build("backend", Backend)
    if place is None:
        raise ConfigError("merging maps needs place recognition: set loop_closure.type (bow, thumbnail)")
    assert backend is not None
    mapper = Mapper(registrar, backend, place, config.mapping)
    try:
        with MapFile.open(a, readonly=True) as fa, MapFile.open(b, readonly=True) as fb:
            ka, ea = load_keyframes(fa, registrar)
            if not ka:
                raise MapError(f"{a} holds no keyframe")
            mapper.preload(ka, ea, hold=True)
            kb, eb = load_keyframes(fb, registrar, len(ka), max(k.segment for k in ka) + 1)
            if not kb:
                raise MapError(f"{b} holds no keyframe")
            tried: list[dict[str, Any]] = []
            found: list[tuple[int, int, F64, F64, str]] = []
            for kf in kb:  # each with its edges to the ones before it; the first placed by a guess (A's origin)
                edges = [e for e in eb if max(e[0], e[1]) == kf.kf_id]
                if kf is kb[0]:
                    edges.append((0, kf.kf_id, se3_inverse(ka[0].T_world_kf) @ kf.T_world_kf, np.zeros((6, 6)), "segment"))
                mapper.preload([kf], edges)
                n = len(mapper.graph.measurements)
                tried += mapper.link(kf)
                found += mapper.graph.measurements[n:]
            links = [t for t in tried if t.get("accepted")]
            if not links:
                raise MapError(f"nothing links {b} to {a}: none of its {len(kb)} keyframes was recognized and verified "
                               f"in {a} ({len(tried)} candidates tried); the maps were not merged")
            poses = mapper.graph.finalize()
            main = mapper.graph.group_of(0)
            placed = {k.kf_id: poses[k.kf_id] for k in kb}
            segments = {k: mapper.graph.group_of(k) for k in placed}
            new = [SavedEdge(x, y, kind, T, info) for x, y, T, info, kind in found]
            tmp = out.with_name(f".{out.name}.partial")
            tmp.write_bytes(Path(a).read_bytes())
            try:
                with MapFile.open(tmp) as fc:
                    fc.append(fb, placed, segments, new, {"merged_from": str(Path(b).resolve())})
                tmp.replace(out)
            finally:
                tmp.unlink(missing_ok=True)
    finally:
        mapper.close()
    n_placed = sum(1 for g in segments.values() if g == main)
    return MergeResult(out, len(ka), len(kb), n_placed, links, len(tried))
