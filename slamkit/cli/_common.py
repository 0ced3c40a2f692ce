"""What the commands share: exit codes, the --config/--set options, and turning a RECORDING argument plus
overrides into a session."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..contract.registry import PluginCatalog
from ..core.errors import SlamkitError
from ..session.recording import Recording, open_recording
from ..session.session import Session

EXIT_OK = 0
EXIT_FAILED = 1  # the command ran, and part of its job failed (it said what)
EXIT_USER = 2  # a user mistake: bad input, bad config, missing file
EXIT_INTERRUPT = 130


def say(line: str) -> None:
    """A line for the user: warnings to stderr, the rest to stdout."""
    print(line, file=sys.stderr if line.startswith("warning:") else sys.stdout, flush=True)


def add_config_options(p: argparse.ArgumentParser, config_help: str = "pipeline YAML (defaults fill what it omits)") -> None:
    p.add_argument("--config", "-c", help=config_help)
    p.add_argument("--set", "-s", action="append", metavar="KEY=VALUE", default=[], help="override a config value")


def split_source_options(overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """(the ``source.*`` overrides, the others)."""
    source = [o for o in overrides if o.startswith("source.")]
    return source, [o for o in overrides if not o.startswith("source.")]


def recording_of(path: str | None, overrides: Sequence[str], default_sample: bool,
                 catalog: PluginCatalog | None = None) -> Recording | None:
    """The recording a command reads: ``path`` with its source detected (or named by ``source.type=``), the source
    ``source.type=`` names alone, or the built-in sample when ``default_sample``; None: the config's own source."""
    source_opts, _ = split_source_options(overrides)
    named = any(o.startswith("source.type=") for o in source_opts)
    if path is not None or named or default_sample:
        return open_recording(path, overrides=source_opts, catalog=catalog)
    return None


def open_session(path: str | None, args: argparse.Namespace, default_sample: bool = False) -> Session:
    """The session of a command's RECORDING, ``--config`` and ``--set`` options."""
    overrides = list(getattr(args, "set", None) or [])
    catalog = PluginCatalog()  # the installed plugins, loaded once for the recording's detection and the config
    recording = recording_of(path, overrides, default_sample, catalog)
    rest = split_source_options(overrides)[1] if recording is not None else overrides
    return Session.open(recording, config=getattr(args, "config", None), overrides=rest, catalog=catalog)


def require(condition: bool, message: str) -> None:
    if not condition:
        raise SlamkitError(message)
