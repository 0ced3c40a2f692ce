"""Logging: a logger per module (``logging.getLogger(__name__)``), a console handler set up by the command line,
and a ``run.log`` in every run folder.

slamkit never configures the root logger's level or format. A run attaches its own file handler for as long as it
runs; the handler keeps only the records of that run: those logged in the run's context (``RUN``), which the run's
own threads (the reader, the mapper, the feature worker) carry with them (``in_run_context``). So two runs in one
process (``slamkit serve``, one per robot) each get their own ``run.log``.

A record logged with ``extra=SAID`` is a line the command's own output has already shown the user (a run's
``log`` callback); console handlers leave it out, the run's log keeps it.
"""

from __future__ import annotations

import contextvars
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["LOG_NAME", "RUN", "SAID", "ConsoleHandler", "PipeTolerantStdout", "RunLog", "console_logging", "in_run_context",
           "parse_level"]

#: the log file of every run folder
LOG_NAME = "run.log"
#: ``extra=`` for a record the user has been shown already
SAID: dict[str, Any] = {"slamkit_said": True}
#: the run whose thread this is (None outside a run)
RUN: contextvars.ContextVar[RunLog | None] = contextvars.ContextVar("slamkit_run", default=None)
#: the loggers slamkit's own records come from (the library and its built-in plugins)
OWN_LOGGERS = ("slamkit", "slamkit_plugins")
_FILE_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-7s %(threadName)s %(name)s: %(message)s"

T = TypeVar("T")


def parse_level(name: str) -> int:
    """``debug``/``info``/``warning``/``error`` (any case) as a logging level; anything else is a ValueError."""
    level = logging.getLevelName(name.upper())
    if not isinstance(level, int):
        raise ValueError(f"unknown log level {name!r} (use debug, info, warning or error)")
    return level


def in_run_context(fn: Callable[..., T]) -> Callable[..., T]:
    """``fn`` to run in another thread as part of the calling thread's run: its records go to that run's log. Each
    call of the result runs in a fresh copy of the caller's context (a context cannot be entered twice at once)."""
    ctx = contextvars.copy_context()

    def run(*args: Any, **kwargs: Any) -> T:
        return ctx.copy().run(fn, *args, **kwargs)

    return run


class _InRun(logging.Filter):
    def __init__(self, run: RunLog) -> None:
        super().__init__()
        self.run = run

    def filter(self, record: logging.LogRecord) -> bool:
        return RUN.get() is self.run


class _NotSaid(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not getattr(record, "slamkit_said", False)


class RunLog:
    """The ``run.log`` of one run folder: every record of the run at INFO and above (DEBUG where the slamkit
    logger is set to it), with thread names and full tracebacks. ``open`` makes the calling thread the run's;
    ``close`` detaches the handler. Where nothing in the process handles slamkit's records (the Python API without
    ``logging.basicConfig``), the run's warnings also go to stderr, as Python's last-resort handler would say
    them."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / LOG_NAME
        self._handlers: list[logging.Handler] = []
        self._token: contextvars.Token[RunLog | None] | None = None

    def open(self) -> None:
        root = logging.getLogger()
        own = logging.getLogger(OWN_LOGGERS[0])
        for name in OWN_LOGGERS:  # a run's log has its INFO lines even where nobody asked for them
            lg = logging.getLogger(name)
            if lg.level == logging.NOTSET:
                lg.setLevel(logging.INFO)
        handler = logging.FileHandler(self.path, encoding="utf-8", delay=False)
        handler.setFormatter(logging.Formatter(_FILE_FORMAT, datefmt="%Y-%m-%d %H:%M:%S"))
        handlers: list[logging.Handler] = [handler]
        if not own.hasHandlers():
            handlers.append(ConsoleHandler(logging.WARNING))
        for h in handlers:
            h.addFilter(_InRun(self))
            root.addHandler(h)  # the root: third-party plugins' loggers reach the run's log too
        self._handlers = handlers
        self._token = RUN.set(self)

    def close(self) -> None:
        root = logging.getLogger()
        for h in self._handlers:
            root.removeHandler(h)
            h.close()
        self._handlers = []
        if self._token is not None:
            try:
                RUN.reset(self._token)
            except ValueError:  # closed from another context than it was opened in: leave that context be
                pass
            self._token = None


class ConsoleHandler(logging.Handler):
    """The command line's console: INFO lines on stdout as they are, warnings and errors on stderr behind
    ``warning:``/``error:``. The streams are looked up at each record (tests and pipes replace them)."""

    def __init__(self, level: int) -> None:
        super().__init__(level)
        self.addFilter(_NotSaid())

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
            if record.levelno >= logging.WARNING:
                print(f"{record.levelname.lower()}: {text}", file=sys.stderr, flush=True)
            elif record.levelno >= logging.INFO:
                print(text, file=sys.stdout, flush=True)
            else:
                print(f"debug: {record.name}: {text}", file=sys.stderr, flush=True)
        except Exception:
            self.handleError(record)


class PipeTolerantStdout:
    """``sys.stdout`` for the length of a command, so that a closed console (``slamkit run ... | head -1``, a
    dropped terminal) never ends a run: once writing raises BrokenPipeError the output goes nowhere (the file
    descriptor too, so that the interpreter's last flush says nothing) and the command goes on."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.broken = False

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                return int(self._stream.write(text))
            except BrokenPipeError:
                self._broke()
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._broke()

    def _broke(self) -> None:
        self.broken = True
        try:
            fd = self._stream.fileno()
        except (AttributeError, OSError, ValueError):  # a stream without a descriptor (a test's capture)
            return
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)

    def __getattr__(self, name: str) -> Any:  # isatty, encoding, fileno ... of the stream
        return getattr(self._stream, name)


class console_logging:
    """The command line's logging while a command runs: a ``ConsoleHandler`` on the root logger at ``level`` and
    slamkit's loggers at it; both undone at the end (``main`` may be called more than once in a process)."""

    def __init__(self, level: int) -> None:
        self.level = level
        self._handler = ConsoleHandler(level)
        self._saved: dict[str, int] = {}

    def __enter__(self) -> console_logging:
        for name in OWN_LOGGERS:
            lg = logging.getLogger(name)
            self._saved[name] = lg.level
            lg.setLevel(min(self.level, logging.INFO))  # run.log keeps INFO whatever the console shows
        logging.getLogger().addHandler(self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        logging.getLogger().removeHandler(self._handler)
        for name, level in self._saved.items():
            logging.getLogger(name).setLevel(level)
