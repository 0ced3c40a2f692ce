"""One base exception for every error a user can cause; the CLI turns each into a one-line message.

Messages name the culprit (file, key path, plugin, frame) and, where there is one, what to do.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = [
    "ConfigError",
    "DataError",
    "MapError",
    "MappingError",
    "OutputError",
    "PluginError",
    "RegistrationError",
    "RunWarning",
    "SlamkitError",
    "SourceError",
    "unknown_message",
]


class SlamkitError(Exception):
    """Base of all errors slamkit reports to a user as one line (no traceback)."""


class ConfigError(SlamkitError):
    """A pipeline configuration is wrong: unknown key, wrong type, bad override."""


class PluginError(SlamkitError):
    """A plugin is unknown, registered twice, or broken (raised while constructing or running)."""


class SourceError(SlamkitError):
    """A recording or device cannot be opened or read: missing file, unreadable image, bad layout."""


class DataError(SlamkitError):
    """Input data is present but unusable: a malformed trajectory, inconsistent sizes, too few samples."""


class MapError(SlamkitError):
    """A map file cannot be used: not a map, damaged, of a newer schema, or not writable."""


class MappingError(SlamkitError):
    """The mapper failed on a keyframe or an edge (a plugin's error, or the mapper's own); the run keeps its
    odometry."""


class OutputError(SlamkitError):
    """An output cannot be written: a folder that is a file or read-only, a full disk, a run folder already used."""


class RunWarning(UserWarning):
    """What a user of the Python API must know about a run (a guessed camera, ground truth that cannot be read,
    where the outputs went when no folder was given): ``slamkit.run`` warns with it, the command line prints it."""


class RegistrationError(SlamkitError):
    """Registration could not produce a result for a reason the caller should record (not a crash)."""


def unknown_message(what: str, name: str, known: Iterable[str]) -> str:
    """``unknown WHAT 'name'; did you mean 'close'? (available: ...)``, for any lookup by name."""
    names = sorted(known)
    close = difflib.get_close_matches(name, names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {name!r}{hint} (available: {', '.join(names) or 'none'})"
