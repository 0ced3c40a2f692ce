"""Plugin discovery and the registry the registration hook fills.

Every plugin module, built-in or third-party, is found through the ``slamkit.plugins`` entry-point group
and registered with one pluggy manager; the core never imports a plugin by name.
"""

from __future__ import annotations

import importlib.metadata
import inspect
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import Any, TypeVar

import pluggy

from ..core.errors import PluginError, unknown_message
from . import hookspecs
from .kinds import KINDS, STAGE_KINDS, StageKind, kind_named, kind_of
from .stages import Plugin, PluginConfig

__all__ = ["ENTRY_POINT_GROUP", "KindRegistry", "PluginCatalog", "PluginInfo", "PluginRegistry", "hookimpl"]

ENTRY_POINT_GROUP = "slamkit.plugins"
hookimpl = pluggy.HookimplMarker(hookspecs.PROJECT)

T = TypeVar("T", bound=type[Plugin[Any]])


@dataclass(frozen=True)
class PluginInfo:
    kind: str
    name: str
    cls: type[Plugin[Any]]
    origin: str  # distribution (package) that registered it

    def describe(self, effective: PluginConfig | None = None) -> dict[str, Any]:
        """The plugin and its config fields: each one's type, class default, description and, given ``effective``
        (what a run uses), its ``value`` there."""
        fields = {}
        for fname, f in self.cls.Config.model_fields.items():
            default = None if f.is_required() else f.get_default(call_default_factory=True)
            fields[fname] = {
                "type": _type_name(f.annotation),
                "default": _jsonable(default),
                "required": f.is_required(),
                "description": f.description or "",
            }
            if effective is not None:
                fields[fname]["value"] = _jsonable(getattr(effective, fname))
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


class KindRegistry:
    """The plugins of one kind, keyed by their class-level ``name``."""

    def __init__(self, kind: StageKind) -> None:
        self.kind = kind
        self._items: dict[str, PluginInfo] = {}

    def get(self, name: str) -> PluginInfo:
        try:
            return self._items[name]
        except KeyError:
            raise PluginError(unknown_message(f"{self.kind.name} plugin", name, self._items)) from None

    def names(self) -> list[str]:
        return sorted(self._items)

    def __iter__(self) -> Iterator[PluginInfo]:
        return iter([self._items[n] for n in self.names()])

    def __contains__(self, name: object) -> bool:
        return name in self._items


class PluginRegistry:
    """What the ``slamkit_register_plugins`` hook receives: ``add`` files a plugin class under its kind."""

    def __init__(self) -> None:
        self.kinds: dict[str, KindRegistry] = {k.name: KindRegistry(k) for k in STAGE_KINDS}
        self.origin = "<unknown>"  # the package whose hook is running, for messages

    def add(self, cls: T) -> T:
        """Register a plugin class (usable as a decorator). Its kind is the stage base it derives from; a name
        already taken in that kind is an error naming both packages."""
        kind = kind_of(cls) if inspect.isclass(cls) else None
        if kind is None:
            bases = ", ".join(f"slamkit.{k.base.__name__}" for k in STAGE_KINDS)
            raise PluginError(f"{self.origin}: {cls!r} is not a plugin class: derive it from one of {bases}")
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise PluginError(f"{self.origin}: {cls.__qualname__} has no class-level `name`")
        if not (inspect.isclass(cls.Config) and issubclass(cls.Config, PluginConfig)):
            raise PluginError(f"{self.origin}: {cls.__qualname__}.Config must derive from PluginConfig")
        items = self.kinds[kind.name]._items
        if name in items:
            other = items[name]
            raise PluginError(f"duplicate {kind.name} plugin {name!r}: registered by {other.origin} "
                              f"({other.cls.__qualname__}) and by {self.origin} ({cls.__qualname__})")
        items[name] = PluginInfo(kind.name, name, cls, self.origin)
        return cls


class PluginCatalog:
    """Loads plugin modules and collects their registrations, one ``KindRegistry`` per stage kind."""

    def __init__(self, extra_plugins: Iterable[ModuleType | object] = (), load_entry_points: bool = True) -> None:
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self._origins: dict[str, str] = {}
        if load_entry_points:
            self._load_entry_points()
        for plugin in extra_plugins:
            if self.pm.is_registered(plugin):  # an installed plugin passed again (a plugin's own tests)
                continue
            name = self.pm.register(plugin)
            if name is not None:
                self._origins.setdefault(name, getattr(plugin, "__name__", name))
        try:
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            raise PluginError(f"plugin {exc.plugin!r} implements a hook slamkit does not define: {exc}") from exc
        self._registry = PluginRegistry()
        for impl in self.pm.hook.slamkit_register_plugins.get_hookimpls():  # registration order
            self._registry.origin = self._origins.get(impl.plugin_name, impl.plugin_name)
            try:
                impl.function(registry=self._registry)
            except PluginError:
                raise
            except Exception as exc:
                raise PluginError(f"plugin {self._registry.origin} failed in slamkit_register_plugins: {exc}") from exc
        self._registry.origin = "<unknown>"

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
                    raise PluginError(f"plugin {ep.name!r} of package {dist_name} failed to import ({ep.value}): "
                                      f"{type(exc).__name__}: {exc}") from exc
                if self.pm.is_registered(plugin):  # one module behind two entry points
                    continue
                self.pm.register(plugin, name=key)
                self._origins[key] = dist_name

    def registry(self, kind: str) -> KindRegistry:
        return self._registry.kinds[kind_named(kind).name]

    def get(self, kind: str, name: str) -> PluginInfo:
        return self.registry(kind).get(name)

    def all(self) -> list[PluginInfo]:
        return [info for k in KINDS for info in self._registry.kinds[k]]
