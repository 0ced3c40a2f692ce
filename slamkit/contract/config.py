"""Pipeline configuration: load, merge, override, validate and resolve, all in one place.

A pipeline YAML has one section per stage kind (``slamkit.contract.kinds``). A stage section names its
plugin with ``type:``; the other keys are validated against that plugin's own config model. A kind of many
stages (``preprocess``, ``sinks``) takes a list of such sections; an optional one may be ``null`` to switch it
off. ``pipeline`` and ``mapping`` hold the core's own settings (``slamkit.contract.settings``). The packaged
``defaults.yaml`` fills whatever a file omits.
"""

from __future__ import annotations

import copy
import difflib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import ValidationError

from ..core.errors import ConfigError, PluginError, SlamkitError, unknown_message
from ..core.text import load_yaml, read_yaml
from .kinds import KINDS, STAGE_KINDS, StageKind
from .registry import PluginCatalog, PluginInfo
from .settings import SETTINGS, MappingSettings, PipelineSettings
from .stages import Plugin, PluginConfig, Source

__all__ = ["ResolvedConfig", "StageSpec", "default_config", "effective_config", "load_config", "parse_override"]

S = TypeVar("S", bound=Plugin[Any])


@dataclass(frozen=True)
class StageSpec:
    """One configured stage: its plugin and its validated config."""

    kind: str
    info: PluginInfo
    config: PluginConfig

    def build(self) -> Plugin[Any]:
        """A new instance of the plugin (each caller gets its own: the mapper's thread has its own stages)."""
        try:
            return self.info.cls(self.config)
        except SlamkitError:
            raise
        except Exception as exc:
            raise PluginError(f"{self.kind} plugin {self.info.name!r} failed to start: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.info.name, **self.config.model_dump(mode="json")}


@dataclass(frozen=True)
class ResolvedConfig:
    """Every stage of a pipeline resolved against its plugin, and the core's settings."""

    stages: dict[str, tuple[StageSpec, ...]]
    pipeline: PipelineSettings
    mapping: MappingSettings

    def stage(self, kind: str) -> StageSpec | None:
        """The stage of a one-stage kind (None where it is switched off)."""
        assert not KINDS[kind].many, kind
        specs = self.stages[kind]
        return specs[0] if specs else None

    def build(self, kind: str, base: type[S]) -> S | None:
        """A new instance of a one-stage kind's plugin, typed as its stage base."""
        spec = self.stage(kind)
        return None if spec is None else _typed(spec.build(), base)

    def build_all(self, kind: str, base: type[S]) -> list[S]:
        """New instances of a many-stage kind's plugins, in order."""
        return [_typed(s.build(), base) for s in self.stages[kind]]

    def build_source(self) -> Source[Any]:
        source = self.build("source", Source)
        assert source is not None  # load_config guarantees a source
        return source

    def with_source(self, **fields: Any) -> ResolvedConfig:
        """This config with the source's config ``fields`` set (validated by the source's config class)."""
        spec = self.stage("source")
        assert spec is not None
        config = type(spec.config).model_validate({**spec.config.model_dump(), **fields})
        return replace(self, stages={**self.stages, "source": (replace(spec, config=config),)})

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for kind in STAGE_KINDS:
            specs = [s.to_dict() for s in self.stages[kind.name]]
            out[kind.name] = specs if kind.many else (specs[0] if specs else None)
        out["pipeline"] = self.pipeline.model_dump(mode="json")
        out["mapping"] = self.mapping.model_dump(mode="json")
        return out

    def dump(self, path: Path) -> None:
        path.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))


def _typed(plugin: Plugin[Any], base: type[S]) -> S:
    assert isinstance(plugin, base), (plugin, base)
    return plugin


def _read_yaml(path: Path) -> dict[str, Any]:
    data = read_yaml(path, "config file", ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a pipeline config must be a mapping of sections, got {type(data).__name__}")
    return data


def default_config() -> dict[str, Any]:
    """The packaged defaults, as the raw mapping a YAML file would give."""
    data: dict[str, Any] = yaml.safe_load(resources.files(__package__).joinpath("defaults.yaml").read_text())
    return data


#: the longest ``--set`` value (a camera or a preprocessor's list fits many times over)
MAX_OVERRIDE_CHARS = 64 * 1024


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.0.c=value`` -> (["a", "b", "0", "c"], value parsed as YAML)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, for example registration.max_iterations=30")
    if len(value) > MAX_OVERRIDE_CHARS:
        raise ConfigError(f"--set {key.strip()}: a value of {len(value)} characters is not a setting")
    try:
        parsed = load_yaml(value) if value.strip() else None
    except yaml.composer.ComposerError as exc:  # an alias or deep nesting: refused, not taken as a string
        raise ConfigError(f"--set {key.strip()}: {exc.problem}") from None
    except yaml.YAMLError:
        parsed = value
    return key.strip().split("."), parsed


def _format_validation(err: ValidationError, prefix: str, fields: Sequence[str] = ()) -> str:
    """The errors as one line; an unknown key gets the nearest of ``fields`` (the model's keys) as a suggestion."""
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in (prefix, *e["loc"]) if p != "")
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            close = difflib.get_close_matches(str(e["loc"][-1]), list(fields), n=1) if e["loc"] else []
            msg = "unknown key" + (f"; did you mean {close[0]!r}?" if close else "")
        elif "input" in e and not isinstance(e["input"], dict):
            msg = f"{msg} (got {e['input']!r})"
        parts.append(f"{loc}: {msg}")
    return "; ".join(parts)


def _resolve_stage(catalog: PluginCatalog, kind: StageKind, raw: Any, where: str, label: str) -> StageSpec:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: {label} must be a mapping with a `type:` key, got {raw!r}")
    if "type" not in raw:
        names = ", ".join(catalog.registry(kind.name).names())
        raise ConfigError(f"{where}: {label}.type is missing (one of: {names})")
    name = raw["type"]
    try:
        info = catalog.get(kind.name, str(name))
    except PluginError as exc:
        raise ConfigError(f"{where}: {label}.type: {exc}") from None
    fields = {k: v for k, v in raw.items() if k != "type"}
    try:
        config = info.cls.Config.model_validate(fields)
    except ValidationError as exc:
        msg = _format_validation(exc, label, list(info.cls.Config.model_fields))
        if "unknown key" in msg:
            msg += f" (valid keys of {name}: {', '.join(info.cls.Config.model_fields) or 'none'})"
        raise ConfigError(f"{where}: {msg}") from None
    return StageSpec(kind.name, info, config)


def _resolve_kind(catalog: PluginCatalog, kind: StageKind, value: Any, where: str) -> tuple[StageSpec, ...]:
    if kind.many:
        value = [] if value is None else value
        if not isinstance(value, list):
            raise ConfigError(f"{where}: {kind.name} must be a list of stages, got {type(value).__name__}")
        return tuple(_resolve_stage(catalog, kind, item, where, f"{kind.name}.{i}") for i, item in enumerate(value))
    if value is None or value == "none":
        if not kind.optional:
            raise ConfigError(f"{where}: section {kind.name!r} is required")
        return ()
    return (_resolve_stage(catalog, kind, value, where, kind.name),)


class _Layers:
    """Defaults <- file <- ``--set`` overrides, merged into one raw mapping, with where each stage key came from.

    A stage section that names another plugin keeps the keys the new plugin also has (the settings every ICP
    variant or feature extractor shares, and any other key of the same name), so that a variant changes only
    what it names. A key the new plugin does not have is dropped if it came from the packaged defaults (the old
    plugin's own defaults) and is an error if the user gave it."""

    def __init__(self, catalog: PluginCatalog) -> None:
        self.catalog = catalog
        self.raw = default_config()
        self.origin: dict[str, str] = {}  # "registration.voxel_m" -> "BASE.yaml" or "--set ..." (defaults: absent)
        self.where = "defaults"

    def file(self, path: Path) -> None:
        self.where = str(path)
        for key, value in _read_yaml(path).items():
            if key not in SECTIONS:
                raise ConfigError(f"{path}: {unknown_message('section', str(key), SECTIONS)}")
            self._section(str(key), value, str(path))

    def override(self, text: str) -> None:
        keys, value = parse_override(text)
        if keys[0] not in SECTIONS:
            raise ConfigError(f"--set {text}: {unknown_message('section', keys[0], SECTIONS)}")
        self.where = f"{self.where} + --set" if "--set" not in self.where else self.where
        if len(keys) == 1:
            self._section(keys[0], value, f"--set {text}")
            return
        node: Any = self.raw
        for i, part in enumerate(keys[:-1]):
            node = _descend(node, part, keys, i, text)
        label, last = ".".join(keys[:-1]), keys[-1]
        if isinstance(node, list):
            try:
                node[int(last)] = value
            except (ValueError, IndexError):
                raise ConfigError(f"--set {text}: {last} is not an index of the list") from None
            return
        if not isinstance(node, dict):
            raise ConfigError(f"--set {text}: {label} is not a section")
        if last == "type" and keys[0] in KINDS and node.get("type") not in (None, value):
            kept = self._retyped(keys[0], label, node, value, f"--set {text}")
            node.clear()
            node.update(kept)
        node[last] = value
        self.origin[f"{label}.{last}"] = f"--set {text}"

    def _section(self, name: str, value: Any, origin: str) -> None:
        """A whole section from a file or ``--set SECTION=...``: a stage section of the same plugin is merged key by
        key, one of another plugin keeps what applies to it; lists and the rest replace what was there."""
        base, given = self.raw.get(name), value
        if name in KINDS and isinstance(base, dict) and isinstance(value, dict):
            if value.get("type", base.get("type")) != base.get("type"):
                base = self._retyped(name, name, base, value["type"], origin)
            value = {**base, **value}
        else:
            self._forget(name)
        self.raw[name] = copy.deepcopy(value)
        for key in _keys(given, name):
            self.origin[key] = origin

    def _retyped(self, kind: str, label: str, node: dict[str, Any], new: Any, origin: str) -> dict[str, Any]:
        """The keys of stage section ``label`` that apply to plugin ``new`` (``origin`` names it)."""
        try:
            fields = self.catalog.get(kind, str(new)).cls.Config.model_fields
        except PluginError:
            return {}  # resolving names the unknown plugin
        kept = {}
        for key, value in node.items():
            given = self.origin.pop(f"{label}.{key}", None)
            if key == "type" or key in fields:
                kept[key] = value
                if given is not None:
                    self.origin[f"{label}.{key}"] = given
            elif given is not None:
                raise ConfigError(f"{given}: {label}.{key} does not apply to {kind} {new!r} (set by {origin}); remove "
                                  f"it, or set it with the type it belongs to (keys of {new}: {', '.join(fields)})")
        return kept

    def _forget(self, name: str) -> None:
        for key in [k for k in self.origin if k == name or k.startswith(f"{name}.")]:
            del self.origin[key]


#: every section a pipeline config may have
SECTIONS = [*KINDS, *SETTINGS]


def _keys(value: Any, prefix: str) -> list[str]:
    """The dotted keys of a stage section (a list's items by index), to remember where each came from."""
    if isinstance(value, dict):
        return [f"{prefix}.{k}" for k in value]
    if isinstance(value, list):
        return [key for i, item in enumerate(value) for key in _keys(item, f"{prefix}.{i}")]
    return []


def _descend(node: Any, part: str, path: list[str], i: int, text: str) -> Any:
    if isinstance(node, list):
        try:
            return node[int(part)]
        except (ValueError, IndexError):
            raise ConfigError(f"--set {text}: {'.'.join(path[: i + 1])} is not an index of the list") from None
    if isinstance(node, dict):
        if node.get(part) is None:
            node[part] = {}
        return node[part]
    raise ConfigError(f"--set {text}: {'.'.join(path[:i])} is not a section")


def _merged(path: Path | None, overrides: Sequence[str], catalog: PluginCatalog) -> tuple[dict[str, Any], str]:
    """Defaults <- file <- ``--set`` overrides, as a raw mapping, and where it came from (for messages)."""
    layers = _Layers(catalog)
    if path is not None:
        layers.file(Path(path))
    for text in overrides:
        layers.override(text)
    return layers.raw, layers.where


def load_config(path: Path | None, overrides: Sequence[str], catalog: PluginCatalog) -> ResolvedConfig:
    """Defaults <- file <- ``--set`` overrides, then every stage validated against its plugin's model."""
    raw, where = _merged(path, overrides, catalog)
    stages = {kind.name: _resolve_kind(catalog, kind, raw.get(kind.name), where) for kind in STAGE_KINDS}
    settings: dict[str, Any] = {}
    for name, model in SETTINGS.items():
        try:
            settings[name] = model.model_validate(raw.get(name) or {})
        except ValidationError as exc:
            raise ConfigError(f"{where}: {_format_validation(exc, name, list(model.model_fields))}") from None
    if stages["features"] and not (stages["matcher"] and stages["estimator"]):
        raise ConfigError(f"{where}: features needs a matcher and an estimator (or set features: null)")
    if not stages["features"] and not stages["registration"]:
        raise ConfigError(f"{where}: features and registration are both off; nothing would estimate motion")
    return ResolvedConfig(stages, settings["pipeline"], settings["mapping"])


def effective_config(catalog: PluginCatalog, kind: str, name: str) -> PluginConfig | None:
    """The config plugin ``name`` of ``kind`` runs with when a pipeline names it on top of the packaged defaults
    (``--set KIND.type=NAME``: the defaults' shared settings kept); None where that does not resolve alone."""
    stage_kind = KINDS[kind]
    try:
        if stage_kind.many:
            listed = [item for item in default_config().get(kind) or [] if isinstance(item, dict) and item.get("type") == name]
            raw = listed[0] if listed else {"type": name}
            return _resolve_stage(catalog, stage_kind, raw, "defaults", kind).config
        spec = load_config(None, [f"{kind}.type={name}"], catalog).stage(kind)
    except ConfigError:
        return None
    return spec.config if spec is not None else None
