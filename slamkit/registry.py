"""Plugin discovery and the typed registries the registration hooks fill.

Every plugin module, built-in or third-party, is found through the ``slamkit.plugins`` entry-point group
and registered with one pluggy manager; the core never imports a plugin by name.
"""

from __future__ import annotations

import difflib
import importlib.metadata
import inspect
from collections.abc import Iterable
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Generic, TypeVar

import pluggy

from . import hookspecs
from .errors import PluginError
from .stages import (
    Backend,
    FeatureExtractor,
    KeyframePolicy,
    Matcher,
    MotionEstimator,
    PlaceRecognizer,
    Plugin,
    PluginConfig,
    Preprocessor,
    Registration,
    Sink,
    Source,
)

__all__ = ["ENTRY_POINT_GROUP", "KINDS", "PluginCatalog", "PluginInfo", "Registry", "hookimpl"]

ENTRY_POINT_GROUP = "slamkit.plugins"
hookimpl = pluggy.HookimplMarker(hookspecs.PROJECT)

P = TypeVar("P", bound=Plugin)


@dataclass(frozen=True)
class Kind:
    name: str
    base: type[Plugin]
    hook: str


#: Pipeline stage kinds, in pipeline order: YAML section names map onto these.
KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind("source", Source, "slamkit_register_sources"),
        Kind("preprocessor", Preprocessor, "slamkit_register_preprocessors"),
        Kind("features", FeatureExtractor, "slamkit_register_features"),
        Kind("matcher", Matcher, "slamkit_register_matchers"),
        Kind("estimator", MotionEstimator, "slamkit_register_estimators"),
        Kind("registration", Registration, "slamkit_register_registrations"),
        Kind("keyframe", KeyframePolicy, "slamkit_register_keyframe_policies"),
        Kind("backend", Backend, "slamkit_register_backends"),
        Kind("place_recognition", PlaceRecognizer, "slamkit_register_place_recognizers"),
        Kind("sink", Sink, "slamkit_register_sinks"),
    )
}


@dataclass(frozen=True)
class PluginInfo:
    kind: str
    name: str
    cls: type[Plugin]
    origin: str  # distribution (package) that registered it

    def describe(self) -> dict[str, Any]:
        fields = {}
        for fname, f in self.cls.Config.model_fields.items():
            default = None if f.is_required() else f.get_default(call_default_factory=True)
            fields[fname] = {
                "type": _type_name(f.annotation),
                "default": _jsonable(default),
                "required": f.is_required(),
                "description": f.description or "",
            }
        return {
            "kind": self.kind,
            "name": self.name,
            "origin": self.origin,
            "class": f"{self.cls.__module__}.{self.cls.__qualname__}",
            "description": self.cls.description(),
            "config": fields,
        }


def _type_name(annotation: Any) -> str:
    if inspect.isclass(annotation):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _jsonable(value: Any) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    return str(value)


class Registry(Generic[P]):
    """The plugins of one kind, keyed by their class-level ``name``."""

    def __init__(self, kind: Kind) -> None:
        self.kind = kind
        self._items: dict[str, PluginInfo] = {}
        self._origin = "<unknown>"

    def add(self, cls: type[P]) -> type[P]:
        """Register a plugin class (usable as a decorator). Duplicate names are errors."""
        kind = self.kind
        if not (inspect.isclass(cls) and issubclass(cls, kind.base)):
            raise PluginError(
                f"{self._origin}: {cls!r} registered as a {kind.name} plugin but does not derive from "
                f"slamkit.stages.{kind.base.__name__}"
            )
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise PluginError(f"{self._origin}: {cls.__qualname__} has no class-level `name`")
        if not (inspect.isclass(cls.Config) and issubclass(cls.Config, PluginConfig)):
            raise PluginError(f"{self._origin}: {cls.__qualname__}.Config must derive from PluginConfig")
        if name in self._items:
            other = self._items[name]
            raise PluginError(
                f"duplicate {kind.name} plugin {name!r}: registered by {other.origin} "
                f"({other.cls.__qualname__}) and by {self._origin} ({cls.__qualname__})"
            )
        self._items[name] = PluginInfo(kind.name, name, cls, self._origin)
        return cls

    def get(self, name: str) -> PluginInfo:
        try:
            return self._items[name]
        except KeyError:
            raise PluginError(unknown_message(f"{self.kind.name} plugin", name, self._items)) from None

    def names(self) -> list[str]:
        return sorted(self._items)

    def __iter__(self) -> Iterable[PluginInfo]:  # type: ignore[override]
        return iter(self._items[n] for n in self.names())

    def __contains__(self, name: object) -> bool:
        return name in self._items


def unknown_message(what: str, name: str, known: Iterable[str]) -> str:
    known = sorted(known)
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {name!r}{hint} (available: {', '.join(known) or 'none'})"


class PluginCatalog:
    """Loads plugin modules and collects their registrations, one registry per stage kind."""

    def __init__(self, extra_plugins: Iterable[ModuleType | object] = (), load_entry_points: bool = True):
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self._origins: dict[str, str] = {}
        if load_entry_points:
            self._load_entry_points()
        for plugin in extra_plugins:
            name = self.pm.register(plugin)
            if name is not None:
                self._origins.setdefault(name, getattr(plugin, "__name__", name))
        try:
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            raise PluginError(f"plugin {exc.plugin!r} implements a hook slamkit does not define: {exc}") from exc
        self.registries: dict[str, Registry[Any]] = {}
        for kind in KINDS.values():
            registry: Registry[Any] = Registry(kind)
            caller = getattr(self.pm.hook, kind.hook)
            for impl in caller.get_hookimpls():  # registration order
                registry._origin = self._origins.get(impl.plugin_name, impl.plugin_name)
                try:
                    impl.function(registry=registry)
                except PluginError:
                    raise
                except Exception as exc:
                    raise PluginError(f"plugin {registry._origin} failed in {kind.hook}: {exc}") from exc
            registry._origin = "<unknown>"
            self.registries[kind.name] = registry

    def _load_entry_points(self) -> None:
        """Register every module of the entry-point group, named ``distribution:entry-point``.

        (pluggy's own loader keys plugins by entry-point name alone, so two packages that chose the same
        name would silently shadow each other.)
        """
        for dist in importlib.metadata.distributions():
            dist_name = dist.metadata["Name"] or "<unnamed distribution>"
            for ep in dist.entry_points:
                if ep.group != ENTRY_POINT_GROUP:
                    continue
                key = f"{dist_name}:{ep.name}"
                if self.pm.has_plugin(key):  # the same distribution seen twice on sys.path
                    continue
                try:
                    plugin = ep.load()
                except Exception as exc:
                    raise PluginError(
                        f"plugin {ep.name!r} of package {dist_name} failed to import ({ep.value}): "
                        f"{type(exc).__name__}: {exc}"
                    ) from exc
                self.pm.register(plugin, name=key)
                self._origins[key] = dist_name

    def registry(self, kind: str) -> Registry[Any]:
        try:
            return self.registries[kind]
        except KeyError:
            raise PluginError(unknown_message("plugin kind", kind, self.registries)) from None

    def get(self, kind: str, name: str) -> PluginInfo:
        return self.registry(kind).get(name)

    def all(self) -> list[PluginInfo]:
        return [info for reg in self.registries.values() for info in reg]
