"""One address for the lab: the Caddyfile of the reverse proxy (Debian's Caddy) on the lab router's host.

With ``proxy_port`` set, Caddy serves the lobby at ``PUBLIC/``, rig R's console at
``PUBLIC/rig/R/`` and replay slot N's console at ``PUBLIC/replay/N/``, so every page of the lab has one origin and shares one ``localStorage``: the
session token a page keeps there after its sign-in is found by the lobby and by every console.
A console's page opens its websocket at its own path without the trailing slash
(``/rig/R``), so each rig's route takes ``/rig/R`` and ``/rig/R/*`` (and nothing of ``/rig/R10``),
strips the prefix and proxies to the console's own port; a browser that asks for ``/rig/R``
itself (no websocket) is sent to ``/rig/R/``, where the page's own relative addresses work.
The file is data from the :class:`~backend.lab.config.Lab`; ``helilab lab proxy`` writes it
into the data folder and runs ``caddy run`` on it.
"""

from __future__ import annotations

import ipaddress
import shutil
from pathlib import Path
from urllib.parse import urlsplit

from backend.lab.config import Lab
from backend.lab.schema import check_address

RIG_PREFIX = "/rig/"
REPLAY_PREFIX = "/replay/"


class ProxyError(RuntimeError):
    """The lab's proxy cannot run (no Caddy on this machine): said before anything starts."""

    user_facing = True


def find_caddy() -> str:
    """The ``caddy`` command's path, or :class:`ProxyError` saying how to get it."""
    path = shutil.which("caddy")
    if path is None:
        raise ProxyError("the lab file sets proxy_port, but there is no caddy command on this machine: install "
                         "Debian's caddy package (apt-get install caddy), or set proxy_port = 0")
    return path


def rig_path(rig: str) -> str:
    """Where the proxy serves ``rig``'s console (a rig name is a path-safe name of the lab file)."""
    return f"{RIG_PREFIX}{rig}/"


def public_console_urls(lab: Lab) -> dict[str, str]:
    """Each rig's console at the lab's one address, in file order."""
    return {r.name: lab.public_url + rig_path(r.name) for r in lab.rigs}


def replay_ports(lab: Lab) -> list[int]:
    """The ports the replay slots' consoles bind to (``replays`` of them from ``replay_port``)."""
    return [lab.replay_port + i for i in range(lab.replays)]


def replay_path(slot: int) -> str:
    """Where the proxy serves replay slot ``slot``'s console (slots count from 1)."""
    return f"{REPLAY_PREFIX}{slot}/"


def public_replay_urls(lab: Lab) -> list[str]:
    """Each replay slot's console at the lab's one address, in slot order."""
    return [lab.public_url + replay_path(i + 1) for i in range(lab.replays)]


def _route(name: str, path: str, upstream: str) -> list[str]:
    """One page's route: ``path`` (its websocket, which the page opens at its own path without the
    slash) and ``path/*``, the prefix taken off; a browser asking for ``path`` itself goes to ``path/``."""
    return [f"\t@{name} path {path} {path}/*",
            f"\thandle @{name} {{",
            f"\t\t@{name}_page {{",
            f"\t\t\tpath {path}",
            "\t\t\tnot header Upgrade *",
            "\t\t}",
            f"\t\tredir @{name}_page {path}/ 308",
            f"\t\turi strip_prefix {path}",
            f"\t\treverse_proxy {upstream}",
            "\t}"]


def listen_address(lab: Lab) -> tuple[str, int]:
    """(host, port) Caddy listens on: the public address's host when it is an IP address, else every
    interface ("")."""
    host = urlsplit(lab.public_url).hostname or ""
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return "", lab.proxy_port
    return host, lab.proxy_port


def site_address(lab: Lab) -> str:
    """Caddy's site address: the public host on ``proxy_port``, https with ``proxy_tls``."""
    host = urlsplit(lab.public_url).hostname or ""
    host = f"[{host}]" if ":" in host else host
    return f"{'https' if lab.proxy_tls else 'http'}://{host}:{lab.proxy_port}"


def _upstream(host: str, port: int) -> str:
    host = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def caddyfile(lab: Lab, console_host: str = "127.0.0.1") -> str:
    """The Caddyfile of ``lab``'s proxy; the consoles and the lobby bind to ``console_host``."""
    if not lab.proxy_port:
        raise ValueError(f"lab {lab.name!r} has no proxy (proxy_port = 0)")
    storage = lab.data / "caddy"
    if any(c in str(storage) for c in '"\\{}') or any(ord(c) < 32 for c in str(storage)):
        raise ProxyError(f"the data folder {str(lab.data)[:200]!r} holds a quote, a backslash, a brace or a "
                         "control character, which a Caddyfile cannot carry: name it otherwise")
    why = check_address(console_host)
    if why:                           # the consoles' address goes into every reverse_proxy line
        raise ProxyError(f"the consoles' address: {why}")
    tls = ("\tauto_https disable_redirects\n\tskip_install_trust\n" if lab.proxy_tls else "\tauto_https off\n")
    out = [f"# the lab {lab.name!r} at {lab.public_url}: the lobby at /, rig R's console at {RIG_PREFIX}R/",
           "# (written by helilab lab proxy from the lab file at each start: edit the lab file instead)",
           "{", "\tadmin off", tls.rstrip("\n"), f'\tstorage file_system "{storage}"',
           "\tlog {", "\t\tlevel ERROR", "\t}", "}", "", f"{site_address(lab)} {{"]
    bind, _ = listen_address(lab)
    if bind:
        out.append(f"\tbind {bind}")
    if lab.proxy_tls:
        out.append("\ttls internal")
    for i, rig in enumerate(lab.rigs):
        out += [f"\t# rig {rig.name}", *_route(f"rig{i}", rig_path(rig.name).rstrip("/"),
                                               _upstream(console_host, lab.console_port + i))]
    for i, port in enumerate(replay_ports(lab)):
        out += [f"\t# replay slot {i + 1}", *_route(f"replay{i + 1}", replay_path(i + 1).rstrip("/"),
                                                    _upstream(console_host, port))]
    out += ["\t@norig path /rig /rig/* /replay /replay/*",
            "\thandle @norig {",
            '\t\trespond "no such page in this lab" 404',
            "\t}",
            "\thandle {",
            f"\t\treverse_proxy {_upstream(console_host, lab.lobby_port)}",
            "\t}",
            "}", ""]
    return "\n".join(out)


def write_caddyfile(lab: Lab, console_host: str = "127.0.0.1") -> Path:
    """Write the proxy's Caddyfile into the lab's data folder and return its path."""
    path = lab.data / "Caddyfile"
    lab.data.mkdir(parents=True, exist_ok=True)
    path.write_text(caddyfile(lab, console_host))
    return path
