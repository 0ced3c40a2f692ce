"""A recording, and the source plugin that reads it."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..contract.registry import PluginCatalog
from ..contract.stages import Source
from ..core.errors import SourceError

__all__ = ["SAMPLE", "Recording", "detect_source", "open_recording", "sample_recording"]

SAMPLE = "sample_room"


def sample_recording() -> Path:
    """The built-in sample recording shipped in the source tree's ``recordings/``."""
    path = Path(__file__).resolve().parents[2] / "recordings" / SAMPLE
    if not path.exists():
        raise SourceError(f"the built-in sample {path} is missing (install slamkit from its source tree with "
                          "`pip install -e .`, or pass a RECORDING path)")
    return path


def detect_source(catalog: PluginCatalog, path: Path) -> str:
    """Name of the source plugin that can open ``path``; an error lists what the sources accept."""
    if not path.exists():
        raise SourceError(f"recording {path} does not exist")
    hits = [info.name for info in catalog.registry("source") if issubclass(info.cls, Source) and info.cls.probe(path)]
    if not hits:
        names = ", ".join(catalog.registry("source").names())
        raise SourceError(f"no source plugin recognizes {path} (sources: {names}); for a TUM folder it needs rgb.txt "
                          "and depth.txt, or name the source with --set source.type=NAME")
    return hits[0]


@dataclass(frozen=True)
class Recording:
    """A recording at ``path`` read by the source plugin ``source`` (None: the configuration's own source, such as
    the synthetic scene), with ``options`` for that source (``source.KEY=VALUE`` overrides)."""

    path: Path | None
    source: str | None
    options: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.path.name if self.path is not None else (self.source or "configured source")

    def overrides(self) -> list[str]:
        """The config overrides that open this recording."""
        out = [] if self.source is None else [f"source.type={self.source}"]
        if self.path is not None:  # absolute: the run's config.yaml then reproduces it from any folder
            out.append(f"source.path={json.dumps(str(self.path.resolve()))}")
        return [*out, *self.options]


def open_recording(
    path: str | Path | None = None, *, source: str | None = None, overrides: Sequence[str] = (),
    catalog: PluginCatalog | None = None,
) -> Recording:
    """A recording at ``path`` (a TUM folder, an MCAP file, an .oni capture...), its source detected unless
    ``source`` names it; ``overrides`` are its source's options (``source.stride=2``). A ``source.type=`` among them
    names the source too. Without a path: the named source alone (a generated scene, a live device), or with no
    source named either, the built-in sample."""
    options = [o for o in overrides if not o.startswith("source.type=")]
    named = [o.partition("=")[2] for o in overrides if o.startswith("source.type=")]
    source = named[-1] if named else source
    if path is None and source is not None:
        return Recording(None, source, tuple(options))
    p = Path(path) if path is not None else sample_recording()
    if source is None:
        source = detect_source(catalog or PluginCatalog(), p)
    elif not p.exists():
        raise SourceError(f"recording {p} does not exist")
    return Recording(p, source, tuple(options))
