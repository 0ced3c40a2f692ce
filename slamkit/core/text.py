"""Reading a user's text file (a config, a camera file, a list, a table) so that every way it can fail is one line
that names the file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .errors import DataError, SlamkitError

__all__ = ["read_text", "read_yaml"]


def read_text(path: Path, what: str, error: type[SlamkitError] = DataError) -> str:
    """The UTF-8 text of ``path``; a missing, unreadable or non-text file raises ``error`` naming it as ``what``."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} {path} is not UTF-8 text (byte {exc.start}); is it the right file?") from None
    except OSError as exc:
        raise error(f"{what} {path} cannot be read: {exc.strerror}") from None


def read_yaml(path: Path, what: str, error: type[SlamkitError] = DataError) -> Any:
    """The YAML content of ``path`` (``yaml.safe_load``); a bad file raises ``error`` naming it and the line."""
    text = read_text(path, what, error)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise error(f"{what} {path}{where}: not valid YAML ({getattr(exc, 'problem', None) or exc})") from None
