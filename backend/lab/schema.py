"""The lab file's schema, one table: every entry with its type, its range or choices and its default.

A lab file (``lab.toml``) has one ``[lab]`` table and arrays of tables ``[[hosts]]``,
``[[routers]]``, ``[[links]]`` and ``[[rigs]]``. :data:`TABLES` says, per table, which entries
it holds; :func:`check_value` is the one place an entry's value is checked against its
:class:`Entry`. The relations between tables (names that must exist, a network that must be a
tree) are checked in :mod:`backend.lab.config`.
"""

from __future__ import annotations

import ipaddress
import math
import re
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

REQUIRED = object()
NAME = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,62}$")         # the bus's rig names, and host names
HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9\-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9\-]{0,61}[A-Za-z0-9])?)*$")
# Zenoh's endpoint: PROTOCOL/HOST:PORT, then optionally #entry=value;... (a tls/ endpoint's certificate files)
ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):([0-9]{1,5})(#[A-Za-z_]+=[^\s;#]+(;[A-Za-z_]+=[^\s;#]+)*)?$")
PROTOCOLS = ("tcp", "tls", "udp", "quic")
MAX_TEXT = 256
MAX_LIST = 16
MAX_ROWS = 64           # hosts, routers, links or rigs in one lab


@dataclass(frozen=True)
class Entry:
    """One entry of a table: its TOML type, default (or :data:`REQUIRED`), range, choices, form."""

    name: str
    kind: str                          # "text", "name", "int", "float", "bool", "endpoint", "address",
    default: Any = REQUIRED            # "endpoints" (a list of endpoints), "origin" (http(s)://HOST[:PORT])
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    doc: str = ""
    lo_open: bool = False              # lo itself is outside the range (a duration above 0)


TABLES: dict[str, tuple[bool, tuple[Entry, ...]]] = {
    # table: (an array of tables?, entries)
    "lab": (False, (
        Entry("name", "name", doc="the lab's name"),
        Entry("lobby", "name", doc="the host of the lab's router and lobby"),
        Entry("lobby_port", "int", 8080, 1, 65535, doc="the lobby page's port"),
        Entry("console_port", "int", 8081, 1, 65535, doc="the first rig console's port (one port a rig)"),
        Entry("replay_port", "int", 0, 0, 65535,
              doc="the first replay console's port, one a slot (0: right after the consoles, console_port + rigs)"),
        Entry("replays", "int", 2, 0, 16, doc="replays the replay service runs at once (0: none, no Replay button)"),
        Entry("replay_idle_s", "float", 120.0, 5.0, 3600.0,
              doc="s a replay runs without a browser on its console (after it starts or its last page closed)"),
        Entry("data", "text", "data", doc="data folder: lab.db, recordings/, the access file (relative to the lab file)"),
        Entry("access", "text", "lab-access.json", doc="the lab's access file, in the data folder"),
        Entry("link_lease_s", "float", 2.0, 0.5, 60.0, doc="s without a word after which a router drops a link"),
        Entry("link_grace_s", "float", 10.0, 1.0, 600.0,
              doc="s a rig flies under a lease without hearing the lease authority before it lands"),
        # the lease authority's settings (helilab access --slot, --idle, --grace, --claim): their
        # defaults are the command line's, their ranges LeasePolicy's (above 0, at most a day)
        Entry("slot_min", "float", 20.0, 0.0, 1440.0, lo_open=True, doc="min a lease lasts"),
        Entry("idle_s", "float", 180.0, 0.0, 86400.0, lo_open=True, doc="s without operator input that end a lease"),
        Entry("grace_s", "float", 10.0, 0.0, 86400.0, lo_open=True,
              doc="s after the operator's last browser left that end a lease"),
        Entry("claim_s", "float", 60.0, 0.0, 86400.0, lo_open=True,
              doc="s a user granted the rig with no console open has to open one (never less than grace_s)"),
        # one address for the lab: Caddy on the lab router's host serves the lobby and every console
        Entry("proxy_port", "int", 0, 0, 65535, doc="the port of the lab's one address (Caddy); 0: no proxy"),
        Entry("proxy_tls", "bool", False, doc="Caddy serves https with its own CA (tls internal)"),
        Entry("public_url", "origin", "",
              doc="the address students type (default http(s)://<the lobby host's address>:<proxy_port>)"),
    )),
    "hosts": (True, (
        Entry("name", "name", doc="the machine's name in this file"),
        Entry("address", "address", doc="its IP address or DNS name"),
    )),
    "routers": (True, (
        Entry("host", "name", doc="the host it runs on (one router a host)"),
        Entry("listen", "endpoints", doc="its endpoints, e.g. [\"tcp/10.0.0.2:7447\"]"),
    )),
    "links": (True, (
        Entry("from", "name", doc="the router (by host) that connects and signs in"),
        Entry("to", "name", doc="the router (by host) it connects to"),
        Entry("endpoint", "endpoint", "", doc="where to connect (default: the 'to' router's first endpoint)"),
    )),
    "rigs": (True, (
        Entry("name", "name", doc="the rig's name on the bus"),
        Entry("host", "name", doc="the host its backend runs on (beside its board)"),
        Entry("rig", "text", "default", doc="rig file: a bundled name or a path relative to the lab file"),
        Entry("plant", "text", "sim", choices=("sim", "zenoh", "hil"), doc="the plant the backend flies"),
        Entry("hil_emulator", "bool", False, doc="with plant hil: an emulated board (no Quanser SDK)"),
    )),
}


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return {int: "an integer", float: "a number", str: "a string"}.get(type(value), type(value).__name__)


def check_endpoint(value: Any) -> str | None:
    """None for a Zenoh endpoint ``proto/host:port`` (tcp, tls, udp, quic), else what is wrong."""
    if not isinstance(value, str):
        return f"must be an endpoint string like tcp/10.0.0.2:7447, got {_type_name(value)}"
    if len(value) > MAX_TEXT:
        return f"is longer than {MAX_TEXT} characters"
    m = ENDPOINT.fullmatch(value)
    if not m:
        return (f"{value[:60]!r} is not an endpoint: expected PROTOCOL/HOST:PORT with PROTOCOL one of "
                f"{', '.join(PROTOCOLS)}, e.g. tcp/10.0.0.2:7447")
    if not 1 <= int(m.group(3)) <= 65535:
        return f"{value!r}: port {m.group(3)} is outside 1..65535"
    return check_address(m.group(2).strip("[]"), prefix=f"{value!r}: ")


def check_address(value: Any, prefix: str = "") -> str | None:
    if not isinstance(value, str):
        return f"must be an address string, got {_type_name(value)}"
    if "%" in value:              # an IPv6 zone: any text after it, which no file built from this may carry
        return f"{prefix}{value[:60]!r}: an address with a zone (%) is not taken; give the plain address"
    try:
        ipaddress.ip_address(value)
        return None
    except ValueError:
        pass
    if re.fullmatch(r"[0-9.]+", value) or not HOSTNAME.fullmatch(value):
        return f"{prefix}{value[:60]!r} is neither an IP address nor a host name"
    return None


def check_origin(value: Any) -> str | None:
    """None for a web origin ``http(s)://HOST[:PORT]`` (no path, query or user), else what is wrong."""
    if not isinstance(value, str):
        return f"must be an address string like https://heli.example.org, got {_type_name(value)}"
    if len(value) > MAX_TEXT:
        return f"is longer than {MAX_TEXT} characters"
    shown = repr(value[:60])
    if any(ord(c) < 33 for c in value):
        return f"{shown} holds spaces or control characters"
    parts = urlsplit(value)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return f"{shown} is not an address: expected http://HOST[:PORT] or https://HOST[:PORT]"
    if parts.path not in ("", "/") or parts.query or parts.fragment or "@" in parts.netloc:
        return f"{shown}: only the scheme, host and port (the lab serves its own paths)"
    try:
        port = parts.port
    except ValueError:
        return f"{shown}: the port is not a number in 1..65535"
    if port == 0:
        return f"{shown}: the port is not a number in 1..65535"
    return check_address(parts.hostname or "", prefix=f"{shown}: ")


def endpoint_host(endpoint: str) -> str:
    """The host part of an endpoint already checked by :func:`check_endpoint`."""
    m = ENDPOINT.fullmatch(endpoint)
    assert m is not None
    return m.group(2).strip("[]")


def check_value(entry: Entry, value: Any) -> str | None:
    """None when ``value`` fits ``entry``, else the problem in words (without the entry's name)."""
    k = entry.kind
    if k in ("text", "name", "address"):
        if not isinstance(value, str):
            return f"must be a string, got {_type_name(value)}"
        if len(value) > MAX_TEXT:
            return f"is longer than {MAX_TEXT} characters"
        if k == "name" and not NAME.fullmatch(value):
            return f"{value[:60]!r} must be 1-63 lowercase letters, digits, '_' or '-'"
        if k == "address":
            return check_address(value)
        if entry.choices and value not in entry.choices:
            return f"must be one of {', '.join(entry.choices)}, got {value[:40]!r}"
        if k == "text" and any(ord(c) < 32 for c in value):
            return "holds control characters"
        return None
    if k == "bool":
        return None if isinstance(value, bool) else f"must be true or false, got {_type_name(value)}"
    if k in ("int", "float"):
        ok = (isinstance(value, int) and not isinstance(value, bool)) or (k == "float" and isinstance(value, float))
        if not ok:
            return f"must be {'an integer' if k == 'int' else 'a number'}, got {_type_name(value)}"
        if not math.isfinite(value):
            return f"must be finite, got {value!r}"
        low = entry.lo is not None and (value <= entry.lo if entry.lo_open else value < entry.lo)
        if low or (entry.hi is not None and value > entry.hi):
            return f"must lie in {'(' if entry.lo_open else '['}{entry.lo:g}, {entry.hi:g}], got {value!r}"
        return None
    if k == "endpoint":
        return None if value == "" and entry.default == "" else check_endpoint(value)
    if k == "origin":
        return None if value == "" and entry.default == "" else check_origin(value)
    if k == "endpoints":
        if not isinstance(value, list):
            return f"must be an array of endpoints, got {_type_name(value)}"
        if not 1 <= len(value) <= MAX_LIST:
            return f"must list 1 to {MAX_LIST} endpoints, got {len(value)}"
        for i, ep in enumerate(value):
            why = check_endpoint(ep)
            if why:
                return f"[{i}] {why}"
        if len(set(value)) != len(value):
            return "lists an endpoint twice"
        return None
    raise AssertionError(f"unknown kind {k!r}")      # the table above is wrong
