"""Live views of a run (Foxglove, Rerun) and of a finished run's folder (``slamkit view``)."""

from __future__ import annotations

from typing import Any

from .live import LiveView, ViewBackend

__all__ = ["LiveView", "ViewBackend", "open_backend"]


def open_backend(kind: str, host: str = "127.0.0.1", port: int | None = None, serve: bool = False,
                 save: str | None = None, spawn: bool | None = None) -> Any:
    """A view backend: ``foxglove`` (a WebSocket server on host:port, 8765) or ``rerun`` (``save`` an .rrd file,
    ``serve`` the web viewer on host:port, 9090, with its data on port + 1, or spawn the viewer where there is a
    display)."""
    if kind == "foxglove":
        from .foxglove_view import FoxgloveBackend

        return FoxgloveBackend(host, 8765 if port is None else port)
    from .rerun_view import RerunBackend

    return RerunBackend(save=save, serve=serve, spawn=spawn, host=host, port=9090 if port is None else port)
