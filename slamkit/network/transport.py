"""Zenoh sessions for the robot and the server, and the keys they use.

The server is a Zenoh peer that listens where it is told (``--listen``, 127.0.0.1 unless told otherwise); a robot
is a Zenoh client that connects to it and opens no port. Multicast scouting is off on both, so neither talks to
anything it was not pointed at. A Zenoh configuration file (``--zenoh-config``, JSON5) is the base when given:
TLS, routers, and anything else Zenoh can do; the options here are set on top of it.

Keys, for a robot ``NAME``: ``slamkit/NAME/frame`` (frames), ``slamkit/NAME/camera`` (the camera, put once per stream
and answered on request), ``slamkit/NAME/end`` (the stream ended), ``slamkit/NAME/pose`` (the server's replies),
``slamkit/NAME/alive`` (the robot's liveliness token); ``slamkit/_server/ID`` (the server's).

With a users file (``slamkit serve --users``) each user is a robot of that name, and the server's Zenoh access
control (``access_control``) holds each to its own keys: user ``NAME`` may send and receive on ``slamkit/NAME/**``
only (and see the server's liveliness), so no robot can stream as another, answer for the server, or read another
robot's frames, cameras or poses; everything else is denied. Zenoh applies it to what passes the server's links,
which is all there is: robots are clients of the server and reach nothing else.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError, SlamkitError
from .wire import ROBOT_NAME

__all__ = ["PRESENCE", "SERVER_SUBSCRIBES", "Credentials", "NetworkError", "access_control", "config_endpoints", "key",
           "open_zenoh", "zenoh_module"]

SERVER_KEY = "slamkit/_server"
#: what the server subscribes to, from every robot (``slamkit/*/WHAT``), and the robots' liveliness it watches
SERVER_SUBSCRIBES = ("frame", "camera", "end")
PRESENCE = "slamkit/*/alive"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: every kind of message Zenoh's access control knows
_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
             "declare_liveliness_subscriber", "liveliness_query"]


class NetworkError(SlamkitError):
    """The network is not what the command needs (no server there, a port in use, refused credentials)."""


def key(robot: str, what: str) -> str:
    return f"slamkit/{robot}/{what}"


@dataclass(frozen=True)
class Credentials:
    """Zenoh user/password authentication: a robot's ``user`` and ``password``; a server's ``users_file`` (one
    ``user:password`` per line, Zenoh's dictionary file)."""

    user: str | None = None
    password: str | None = None
    users_file: Path | None = None
    #: the users file's user names: each the one robot that user may be
    users: tuple[str, ...] = ()

    @classmethod
    def for_robot(cls, user: str | None, password_file: str | None, env_password: str | None) -> Credentials:
        if user is None:
            return cls()
        password = env_password
        if password_file is not None:
            try:
                password = Path(password_file).read_text(encoding="utf-8").strip()
            except (OSError, UnicodeDecodeError) as exc:
                raise ConfigError(f"{password_file}: cannot read the password ({exc})") from None
        if not password:
            raise ConfigError(f"--user {user} needs a password: --password-file FILE or SLAMKIT_PASSWORD")
        return cls(user, password)

    @classmethod
    def for_server(cls, users_file: str | None) -> Credentials:
        if users_file is None:
            return cls()
        path = Path(users_file)
        try:
            lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read the users file ({exc})") from None
        if not lines or any(":" not in ln for ln in lines):
            raise ConfigError(f"{path}: a users file holds one 'user:password' per line")
        users = tuple(ln.split(":", 1)[0] for ln in lines)
        for n, user in enumerate(users, 1):
            if not ROBOT_NAME.fullmatch(user):
                raise ConfigError(f"{path} line {n}: user {user!r} cannot name a robot (a user streams as the robot "
                                  "of its name: 1-64 letters, digits, '_' or '-', starting with a letter or digit)")
        return cls(users_file=path.resolve(), users=users)

    def zenoh(self) -> dict[str, Any] | None:
        auth: dict[str, Any] = {}
        if self.user is not None:
            auth.update(user=self.user, password=self.password)
        if self.users_file is not None:
            auth["dictionary_file"] = str(self.users_file)
        return auth or None


def access_control(users: tuple[str, ...]) -> dict[str, Any]:
    """Zenoh's access control for a server whose robots are ``users``: each user only on its own robot's keys, every
    user told of the server's liveliness, nothing else."""
    rules: list[dict[str, Any]] = [
        {"id": "server-presence-out", "permission": "allow", "flows": ["egress"], "key_exprs": [f"{SERVER_KEY}/**"],
         "messages": ["liveliness_token", "reply"]},
        # (a client sends a put only where it knows a subscriber: the server's wildcard subscriptions must reach it)
        {"id": "server-subscriptions", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber"],
         "key_exprs": [f"slamkit/*/{what}" for what in SERVER_SUBSCRIBES] + [PRESENCE]},
        {"id": "server-presence-in", "permission": "allow", "flows": ["ingress"], "key_exprs": [f"{SERVER_KEY}/**"],
         "messages": ["declare_liveliness_subscriber", "liveliness_query"]},
    ]
    rules += [{"id": f"robot-{u}", "permission": "allow", "flows": ["ingress", "egress"], "messages": _MESSAGES,
               "key_exprs": [key(u, "**")]} for u in users]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": f"user-{u}", "usernames": [u]} for u in users],
            "policies": [{"rules": [*(r["id"] for r in rules[:3]), f"robot-{u}"], "subjects": [f"user-{u}"]}
                         for u in users]}


def config_endpoints(config_file: str, what: str) -> list[str]:
    """The ``what`` (listen, connect) endpoints a Zenoh configuration file names (per mode or for all)."""
    try:
        cfg = zenoh_module().Config.from_file(config_file)
        value = json.loads(cfg.get_json(f"{what}/endpoints"))
    except ConfigError:
        raise
    except Exception as exc:  # zenoh's own ZError for a missing or invalid file
        raise ConfigError(f"{config_file}: not a Zenoh configuration ({exc})") from None
    if isinstance(value, dict):  # (per mode: {"router": [...], "peer": [...]})
        return [str(e) for endpoints in value.values() for e in (endpoints or [])]
    return [str(e) for e in value or []]


def zenoh_module() -> Any:
    try:
        import zenoh
    except ImportError:
        raise ConfigError("streaming needs Zenoh: pip install 'slamkit[stream]'") from None
    return zenoh


def _config(mode: str, listen: list[str] | None, connect: list[str] | None, credentials: Credentials,
            config_file: str | None, timeout_s: float, max_message_bytes: int | None = None) -> Any:
    zenoh = zenoh_module()
    if config_file is not None:
        try:
            cfg = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises its own ZError for a missing or invalid file
            raise ConfigError(f"{config_file}: not a Zenoh configuration ({exc})") from None
    else:
        cfg = zenoh.Config()
    values: dict[str, Any] = {"mode": mode, "scouting/multicast/enabled": False, "scouting/gossip/enabled": False}
    if listen is not None:
        values["listen/endpoints"] = listen
    if connect is not None:
        values["connect/endpoints"] = connect
        values["connect/timeout_ms"] = round(timeout_s * 1000)
        values["connect/exit_on_failure"] = True
        # a client comes back within a second of its server: the gap is what the robot's buffer must hold
        values["connect/retry"] = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
    auth = credentials.zenoh()
    if auth is not None:
        values["transport/auth/usrpwd"] = auth
    if credentials.users:
        values["access_control"] = access_control(credentials.users)
    if max_message_bytes is not None:  # (Zenoh drops a bigger message before assembling it; the link stays)
        values["transport/link/rx/max_message_size"] = max_message_bytes
    for name, value in values.items():
        try:
            cfg.insert_json5(name, json.dumps(value))
        except Exception as exc:
            raise ConfigError(f"Zenoh setting {name} = {value!r}: {exc}") from None
    return cfg


def open_zenoh(mode: str, *, listen: list[str] | None = None, connect: list[str] | None = None,
               credentials: Credentials = Credentials(), config_file: str | None = None, timeout_s: float = 5.0,
               max_message_bytes: int | None = None) -> Any:
    """A Zenoh session: a ``peer`` that listens on ``listen``, or a ``client`` that connects to ``connect`` within
    ``timeout_s`` (not there, or refused: a NetworkError that says so); ``max_message_bytes``: the largest message
    it takes in."""
    zenoh = zenoh_module()
    cfg = _config(mode, listen, connect, credentials, config_file, timeout_s, max_message_bytes)
    try:
        return zenoh.open(cfg)
    except Exception as exc:  # zenoh.ZError: a port in use, nothing listening, credentials refused
        text = str(exc).split(" at /")[0]
        if connect is not None:
            raise NetworkError(f"cannot connect to {', '.join(connect)} within {timeout_s:g} s: no slamkit serve "
                               f"there, or it refused this robot's user/password ({text})") from None
        raise NetworkError(f"cannot listen on {', '.join(listen or ['(config file)'])}: {text}") from None
