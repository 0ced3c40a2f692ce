"""Pipeline configuration: load, merge, override, validate and resolve, all in one place.

A pipeline YAML has one section per stage. A stage section names its plugin with ``type:``; the other keys
are validated against that plugin's own config model. ``preprocess`` and ``sinks`` are lists of such
sections; ``features`` and ``registration`` may be ``null`` to switch that stage off. ``pipeline`` holds the
core's own settings (:class:`PipelineSettings`). The packaged ``defaults.yaml`` fills whatever a file omits.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal, cast

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import ConfigError, PluginError
from .registry import PluginCatalog, PluginInfo, unknown_message
from .stages import Plugin, PluginConfig, Source

__all__ = ["MappingSettings", "PipelineSettings", "ResolvedConfig", "StageSpec", "load_config", "parse_override"]

#: YAML section -> (plugin kind, is a list, may be null)
SECTIONS: dict[str, tuple[str, bool, bool]] = {
    "source": ("source", False, False),
    "preprocess": ("preprocessor", True, False),
    "features": ("features", False, True),
    "matcher": ("matcher", False, True),
    "estimator": ("estimator", False, True),
    "registration": ("registration", False, True),
    "keyframes": ("keyframe", False, False),
    "backend": ("backend", False, False),
    "loop_closure": ("place_recognition", False, True),
    "sinks": ("sink", True, False),
}


class PipelineSettings(BaseModel):
    """The core's own settings: tracking acceptance and run control."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_frames: int | None = Field(None, ge=1, description="stop after this many frames")
    min_inliers: int = Field(
        12, ge=3, description="feature inliers needed to accept a feature estimate (with fewer it only seeds ICP, "
        "which must then converge: with pipeline.fallback_must_converge)"
    )
    min_fitness: float = Field(
        0.3, ge=0.0, le=1.0, description="ICP overlap (fraction of points matched) needed to accept ICP"
    )
    max_rmse_m: float = Field(0.05, gt=0, description="ICP RMSE above which the result is rejected")
    max_icp_deviation_m: float = Field(
        0.10,
        gt=0,
        description="when ICP moves further than this from the feature estimate, keep the one that fits the depth better",
    )
    fallback: Literal["constant_velocity", "identity"] = Field(
        "constant_velocity", description="initial guess for ICP when the feature estimate fails"
    )
    fallback_must_converge: bool = Field(
        True, description="reject ICP started from the fallback guess unless it converged (nothing else confirms it)"
    )
    flow_tracking: bool = Field(
        True, description="between keyframes, follow the keyframe's keypoints with optical flow instead of matching"
    )
    flow_min_tracks: int = Field(40, ge=3, description="fewer surviving flow tracks: extract and match features")
    new_segment_after: int = Field(
        15, ge=0, description="after this many frames lost in a row (re-localization included), start a new segment at "
        "the next frame with depth and features, placed where tracking was lost until an edge joins it (0: never)"
    )
    rolling_shutter: bool = Field(
        True, description="undo the depth camera's rolling shutter (camera depth_readout_s) with the source's velocity "
        "or else the motion model's (false: no deskew at all)"
    )
    preload: bool = Field(
        False, description="decode the whole recording before processing (benchmarks: no reader thread sharing the cores)"
    )
    progress: bool = Field(True, description="show a progress bar on stderr")


class MappingSettings(BaseModel):
    """The core's mapping settings: extra pose-graph edges, loop-closure verification, map outputs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    local_edges: int = Field(
        3, ge=0, description="also register each new keyframe to this many earlier ones (besides the odometry edge)"
    )
    revisit: bool = Field(
        True, description="before adding a keyframe, return to an earlier one near the tracked pose if it registers"
    )
    loop_candidates: int = Field(2, ge=0, description="place-recognition candidates verified per keyframe")
    loop_min_separation: int = Field(10, ge=1, description="keyframes between the two ends of a loop")
    loop_min_similarity: float = Field(0.35, ge=0, le=1, description="place-recognition score to try a candidate")
    loop_min_inliers: int = Field(40, ge=6, description="feature inliers a loop closure needs")
    map_voxel_m: float = Field(0.02, gt=0, description="voxel size of the fused map.ply")
    map_max_depth_m: float = Field(3.5, gt=0, description="depth beyond which points are left out of the map")
    floorplan_cell_m: float = Field(0.02, gt=0, description="cell size of floorplan.png")
    background: bool = Field(True, description="process keyframes (graph, loop closure) in a worker thread")
    hot_keyframes: int | None = Field(
        10, ge=1, description="keyframes whose registration structures stay in memory: one unused for this many "
        "new keyframes gives them back (the registration rebuilds them if it is used again); null keeps all"
    )


#: the core's own settings sections
SETTINGS: dict[str, type[BaseModel]] = {"pipeline": PipelineSettings, "mapping": MappingSettings}


@dataclass(frozen=True)
class StageSpec:
    section: str
    info: PluginInfo
    config: PluginConfig

    def build(self) -> Plugin:
        try:
            return self.info.cls(self.config)
        except Exception as exc:
            from .errors import SlamkitError

            if isinstance(exc, SlamkitError):
                raise
            raise PluginError(f"{self.info.kind} plugin {self.info.name!r} failed to start: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.info.name, **self.config.model_dump(mode="json")}


@dataclass(frozen=True)
class ResolvedConfig:
    stages: dict[str, StageSpec | list[StageSpec] | None]
    pipeline: PipelineSettings
    mapping: MappingSettings = field(default_factory=MappingSettings)

    def stage(self, section: str) -> StageSpec | None:
        spec = self.stages[section]
        assert not isinstance(spec, list)
        return spec

    def stage_list(self, section: str) -> list[StageSpec]:
        spec = self.stages[section]
        assert isinstance(spec, list)
        return spec

    def build_source(self) -> Source:
        spec = self.stage("source")
        assert spec is not None  # load_config guarantees a source
        return cast(Source, spec.build())

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for section, spec in self.stages.items():
            if isinstance(spec, list):
                out[section] = [s.to_dict() for s in spec]
            else:
                out[section] = None if spec is None else spec.to_dict()
        out["pipeline"] = self.pipeline.model_dump(mode="json")
        out["mapping"] = self.mapping.model_dump(mode="json")
        return out

    def dump(self, path: Path) -> None:
        path.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a pipeline config must be a mapping of sections, got {type(data).__name__}")
    return data


def default_config() -> dict[str, Any]:
    text = resources.files("slamkit").joinpath("defaults.yaml").read_text()
    return yaml.safe_load(text)


def _merge_section(base: Any, new: Any) -> Any:
    """A stage section that keeps its plugin type is merged key by key; a new type replaces it whole."""
    if isinstance(base, dict) and isinstance(new, dict) and new.get("type", base.get("type")) == base.get("type"):
        return {**base, **new}
    return copy.deepcopy(new)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.0.c=value`` -> (["a", "b", "0", "c"], value parsed as YAML)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, for example registration.max_iterations=30")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        parsed = value
    return key.strip().split("."), parsed


def _apply_override(raw: dict[str, Any], path: list[str], value: Any, text: str) -> None:
    node: Any = raw
    for i, part in enumerate(path[:-1]):
        if isinstance(node, list):
            try:
                node = node[int(part)]
            except (ValueError, IndexError):
                raise ConfigError(f"--set {text}: {'.'.join(path[: i + 1])} is not an index of the list") from None
        elif isinstance(node, dict):
            if node.get(part) is None:
                node[part] = {}
            node = node[part]
        else:
            raise ConfigError(f"--set {text}: {'.'.join(path[:i])} is not a section")
    last = path[-1]
    if isinstance(node, list):
        try:
            node[int(last)] = value
        except (ValueError, IndexError):
            raise ConfigError(f"--set {text}: {last} is not an index of the list") from None
    elif isinstance(node, dict):
        if last == "type" and node.get("type") not in (None, value):
            node.clear()  # a different plugin: the old plugin's keys do not apply
        node[last] = value
    else:
        raise ConfigError(f"--set {text}: {'.'.join(path[:-1])} is not a section")


def _format_validation(err: ValidationError, prefix: str) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in (prefix, *e["loc"]) if p != "")
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif "input" in e and not isinstance(e["input"], dict):
            msg = f"{msg} (got {e['input']!r})"
        parts.append(f"{loc}: {msg}")
    return "; ".join(parts)


def _resolve_stage(
    catalog: PluginCatalog, section: str, kind: str, raw: Any, where: str, label: str
) -> StageSpec:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: {label} must be a mapping with a `type:` key, got {raw!r}")
    if "type" not in raw:
        names = ", ".join(catalog.registry(kind).names())
        raise ConfigError(f"{where}: {label}.type is missing (one of: {names})")
    name = raw["type"]
    try:
        info = catalog.get(kind, str(name))
    except PluginError as exc:
        raise ConfigError(f"{where}: {label}.type: {exc}") from None
    fields = {k: v for k, v in raw.items() if k != "type"}
    try:
        config = info.cls.Config.model_validate(fields)
    except ValidationError as exc:
        msg = _format_validation(exc, label)
        if "unknown key" in msg:
            msg += f" (valid keys of {name}: {', '.join(info.cls.Config.model_fields) or 'none'})"
        raise ConfigError(f"{where}: {msg}") from None
    return StageSpec(section, info, config)


def load_config(
    path: Path | None, overrides: list[str] | tuple[str, ...], catalog: PluginCatalog
) -> ResolvedConfig:
    """Defaults <- file <- ``--set`` overrides, then every stage validated against its plugin's model."""
    raw = default_config()
    where = "defaults"
    if path is not None:
        user = _read_yaml(Path(path))
        where = str(path)
        valid = [*SECTIONS, *SETTINGS]
        for key, value in user.items():
            if key not in valid:
                raise ConfigError(f"{where}: {unknown_message('section', str(key), valid)}")
            raw[key] = _merge_section(raw.get(key), value)
    for text in overrides:
        keys, value = parse_override(text)
        if keys[0] not in SECTIONS and keys[0] not in SETTINGS:
            raise ConfigError(f"--set {text}: {unknown_message('section', keys[0], [*SECTIONS, *SETTINGS])}")
        if len(keys) == 1:
            raw[keys[0]] = value
        else:
            _apply_override(raw, keys, value, text)
        where = f"{where} + --set" if "--set" not in where else where

    stages: dict[str, StageSpec | list[StageSpec] | None] = {}
    for section, (kind, is_list, nullable) in SECTIONS.items():
        value = raw.get(section)
        if is_list:
            value = [] if value is None else value
            if not isinstance(value, list):
                raise ConfigError(f"{where}: {section} must be a list of stages, got {type(value).__name__}")
            stages[section] = [
                _resolve_stage(catalog, section, kind, item, where, f"{section}.{i}") for i, item in enumerate(value)
            ]
        elif value is None or value == "none":
            if not nullable:
                raise ConfigError(f"{where}: section {section!r} is required")
            stages[section] = None
        else:
            stages[section] = _resolve_stage(catalog, section, kind, value, where, section)
    settings = {}
    for name, model in SETTINGS.items():
        try:
            settings[name] = model.model_validate(raw.get(name) or {})
        except ValidationError as exc:
            raise ConfigError(f"{where}: {_format_validation(exc, name)}") from None
    if stages["features"] is not None and (stages["matcher"] is None or stages["estimator"] is None):
        raise ConfigError(f"{where}: features needs a matcher and an estimator (or set features: null)")
    if stages["features"] is None and stages["registration"] is None:
        raise ConfigError(f"{where}: features and registration are both off; nothing would estimate motion")
    return ResolvedConfig(stages, settings["pipeline"], settings["mapping"])  # type: ignore[arg-type]
