"""Opening Zenoh sessions the one way helilab does: multicast scouting off, explicit endpoints."""

from __future__ import annotations

import contextlib
import json
import socket
from collections.abc import Iterator, Sequence
from typing import Any

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
CONNECT_TIMEOUT_S = 10.0


class SessionError(RuntimeError):
    """A session that cannot be opened as asked, with what to do instead."""

    user_facing = True


def make_config(mode: str = "client", listen: Sequence[str] = (), connect: Sequence[str] = (),
                auth: tuple[str, str] | None = None, settings: dict[str, Any] | None = None) -> zenoh.Config:
    """A Zenoh configuration with multicast scouting off and the given endpoints.

    ``mode`` is ``"client"`` (connects to a router), ``"peer"`` or ``"router"``. A client
    with no endpoint connects to :data:`DEFAULT_ENDPOINT`, the router ``helilab up`` starts.
    ``auth`` is the (user, password) the session signs in with; ``settings`` are further
    entries by path (a router's ``access_control`` and user dictionary).
    """
    if mode not in ("client", "peer", "router"):
        raise SessionError(f"zenoh mode must be client, peer or router, got {mode!r}")
    if mode == "client" and listen:
        raise SessionError(f"a client cannot listen (--listen {' '.join(listen)}): connect to a router with "
                           "--connect, run one with 'helilab router --listen ...', or use --mode peer")
    if mode == "client" and not connect:
        connect = [DEFAULT_ENDPOINT]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # a client started beside its router waits for it instead of failing at once
    conf.insert_json5("connect/timeout_ms", json.dumps({"client": int(CONNECT_TIMEOUT_S * 1000)}))
    if auth is not None:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": auth[0], "password": auth[1]}))
    for path, value in (settings or {}).items():
        conf.insert_json5(path, json.dumps(value))
    return conf


@contextlib.contextmanager
def open_session(mode: str = "client", listen: Sequence[str] = (), connect: Sequence[str] = (),
                 auth: tuple[str, str] | None = None, settings: dict[str, Any] | None = None
                 ) -> Iterator[zenoh.Session]:
    """Open a session and always close it (an open session can hang a Python process at exit).

    A client that finds no router within :data:`CONNECT_TIMEOUT_S` raises :class:`SessionError`
    naming the endpoints it tried.
    """
    conf = make_config(mode, listen, connect, auth, settings)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        where = ", ".join(connect) or (DEFAULT_ENDPOINT if mode == "client" else ", ".join(listen))
        why = str(exc).split(" at ", 1)[0]          # Zenoh's text, without its source location
        raise SessionError(_no_session(mode, where, why, auth is not None)) from None
    try:
        yield session
    finally:
        session.close()


def _answers(endpoint: str, timeout: float = 0.5) -> bool:
    """Something accepts TCP connections at ``tcp/HOST:PORT`` (a router that refused the session)."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return False
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def _no_session(mode: str, where: str, why: str, signed: bool) -> str:
    """Why no session opened, with the fix: a router that answered refused this client's
    credentials (or its lack of them); else no router answers there."""
    if mode == "client" and any(_answers(e.strip()) for e in where.split(",")):
        if signed:
            return (f"the router at {where} answered but refused this identity's credentials ({why}): the lab "
                    "file (--lab-config) is another lab's or older than the router's; use the lab's own")
        return (f"the router at {where} answered but refused a client without the lab's credentials ({why}): "
                "pass --lab-config FILE, the lab file (lab-access.json in the lab's data folder)")
    return (f"could not open a Zenoh {mode} session with {where} ({why}); is a router running there? "
            "'helilab router' or 'helilab up' starts one")

