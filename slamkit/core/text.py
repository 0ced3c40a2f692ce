"""Reading a user's text file (a config, a camera file, a list, a table) so that every way it can fail is one line
that names the file, and no file can take unbounded memory or time: regular files of at most ``MAX_TEXT_BYTES``,
YAML without aliases (a few hundred bytes of nested aliases expand to millions of nodes) and at most
``MAX_YAML_DEPTH`` levels deep."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml

from .errors import DataError, SlamkitError

__all__ = ["MAX_TEXT_BYTES", "MAX_YAML_DEPTH", "load_yaml", "read_text", "read_yaml"]

#: the largest text file slamkit reads (a config, a camera file, a TUM list of a long recording is far below it)
MAX_TEXT_BYTES = 16 * 2**20
MAX_YAML_DEPTH = 32


class _BoundedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses aliases and nesting deeper than ``MAX_YAML_DEPTH``."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        mark = self.get_mark()  # (the reader's position: at or just past the node)
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed", mark)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_YAML_DEPTH} levels", mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def load_yaml(text: str) -> Any:
    """``text`` as YAML, safely and boundedly (``yaml.YAMLError`` for what it refuses)."""
    return yaml.load(text, Loader=_BoundedLoader)  # (a SafeLoader: no arbitrary objects)


def read_text(path: Path, what: str, error: type[SlamkitError] = DataError) -> str:
    """The UTF-8 text of ``path``; a missing, unreadable, non-text, too large or not regular file (a device, a FIFO)
    raises ``error`` naming it as ``what``."""
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            if stat.S_ISDIR(info.st_mode):
                raise IsADirectoryError
            raise error(f"{what} {path} is not a regular file (a device, a pipe?); give a file")
        if info.st_size > MAX_TEXT_BYTES:
            raise error(f"{what} {path} is {info.st_size / 2**20:.0f} MiB; a {what} of over "
                        f"{MAX_TEXT_BYTES // 2**20} MiB is not one")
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
        return load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise error(f"{what} {path}{where}: not valid YAML ({getattr(exc, 'problem', None) or exc})") from None
