"""What each host of a lab runs: its router, its rigs' backends and recorders and their link guard, and on the lobby's host
the lease authority, the session index, the replay service (with ``replays``), the rigs' consoles, the lobby and
(with ``proxy_port``) the proxy.

The plan is data (:class:`Part`: a name, a ``helilab`` command line, a stage); the command
line runs it (``helilab lab up``, ``helilab lab node``). Stages start in order and stop in
reverse, except that every backend stops first, so the motors are at 0 V before anything
else goes; the routers go last.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from backend.lab.config import Lab, Rig
from backend.lab.proxy import public_console_urls, public_replay_urls, replay_ports
from backend.lab.schema import TABLES

ROUTER, BACKEND, SERVICE, CONSOLE = 0, 1, 2, 3
NAME_LINE = re.compile(r'^name\s*=.*$', re.M)


@dataclass(frozen=True)
class Part:
    """One process of the lab: ``argv`` after ``helilab --log-level L``."""

    name: str
    argv: tuple[str, ...]
    stage: int
    rig: str = ""
    url: str = ""                  # what it serves, once it answers
    public: str = ""               # where students open it (the lab's one address), if not at url


def rig_file(rig: Rig, data: Path) -> Path:
    """The rig's own rig file in the data folder: its rig file with ``name`` set to the lab's name
    for it, so each rig of the lab has its own keys on the bus."""
    from plant.params import RIGS_DIR, load_rig

    src = Path(rig.rig) if Path(rig.rig).suffix else RIGS_DIR / f"{rig.rig}.toml"
    text = src.read_text()
    head, sep, rest = text.partition("\n[")              # the top-level entries come before any table
    line = f'name = "{rig.name}"'
    head = NAME_LINE.sub(line, head, count=1) if NAME_LINE.search(head) else f"{line}\n{head}"
    out = data / "rigs" / f"{rig.name}.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(head + sep + rest)
    if load_rig(out).name != rig.name:        # the copy must be the rig it claims to be
        raise ValueError(f"{out}: could not name the rig {rig.name!r}")
    return out


def host_parts(lab: Lab, host: str, lab_file: Path, console_host: str = "127.0.0.1") -> list[Part]:
    """The processes ``host`` runs for ``lab``, in start order."""
    if host not in lab.hosts:
        raise KeyError(f"no host {host!r} in the lab file; its hosts are {', '.join(lab.hosts)}")
    access = str(lab.access)
    ep = lab.endpoint_of(host)
    parts = [Part(f"router {host}", ("lab", "router", "--lab", str(lab_file), "--host", host), ROUTER)]
    for rig in lab.rigs_on(host):
        rf = str(rig_file(rig, lab.data))
        net = ("--connect", ep, "--lab-config", access)
        plant = ("--plant", rig.plant) + (("--hil-emulator",) if rig.hil_emulator else ())
        parts.append(Part(f"backend {rig.name}", ("backend", "--rig", rf, *net, *plant, "--leases", "--rt"),
                          BACKEND, rig.name))
        parts.append(Part(f"recorder {rig.name}", ("record", "--service", "--rig", rf, *net,
                                                   "--out", str(lab.data / "recordings" / rig.name), "--leases"),
                          SERVICE, rig.name))
    if lab.rigs_on(host):
        parts.append(Part(f"link guard {host}", ("lab", "guard", "--lab", str(lab_file), "--host", host), SERVICE))
    if host == lab.lobby:
        net = ("--connect", ep, "--lab-config", access)
        rigs = [a for r in lab.rigs for a in ("--rig", str(rig_file(r, lab.data)))]
        if lab.rigs:
            parts.append(Part("lease authority", ("access", *rigs, *net, "--lab-db", str(lab.data / "lab.db"),
                                                  *lease_argv(lab)), SERVICE))
            parts.append(Part("session index", ("lab", "index", "--lab", str(lab_file)), SERVICE))
        if lab.rigs and lab.replays:
            parts.append(Part("replay service", ("replays", "--lab", str(lab_file), "--host", console_host,
                                                 "--replay-dir", str(replay_dir(lab))), SERVICE))
        public = public_console_urls(lab) if lab.proxy_port else {}
        origin = ("--public-origin", lab.public_url) if lab.proxy_port else ()
        if lab.rigs and lab.proxy_port:
            parts.append(Part("proxy", ("lab", "proxy", "--lab", str(lab_file), "--console-host", console_host),
                              CONSOLE))
        for i, rig in enumerate(lab.rigs):
            port = lab.console_port + i
            parts.append(Part(f"console {rig.name}", ("ui", "--rig", str(rig_file(rig, lab.data)), *net,
                                                       "--host", console_host, "--port", str(port), "--sign-in",
                                                       *origin),
                              CONSOLE, rig.name, f"http://{console_host}:{port}", public.get(rig.name, "")))
        if lab.rigs:
            parts.append(Part("lobby", ("lobby", "--lab", str(lab_file), "--host", console_host), CONSOLE,
                              url=f"http://{console_host}:{lab.lobby_port}",
                              public=lab.public_url + "/" if lab.proxy_port else ""))
    return parts


def lease_argv(lab: Lab) -> tuple[str, ...]:
    """The lab file's lease settings as ``helilab access`` takes them (``--slot`` in minutes)."""
    return ("--slot", repr(lab.slot_min), "--idle", repr(lab.idle_s), "--grace", repr(lab.grace_s),
            "--claim", repr(lab.claim_s))


def console_urls(lab: Lab, console_host: str = "127.0.0.1") -> dict[str, str]:
    """Each rig's console address as students open it, in file order: under the lab's one address
    with a proxy, else its own port (one a rig from ``console_port``)."""
    if lab.proxy_port:
        return public_console_urls(lab)
    return {rig.name: f"http://{console_host}:{lab.console_port + i}" for i, rig in enumerate(lab.rigs)}


def replay_urls(lab: Lab, console_host: str = "127.0.0.1") -> list[str]:
    """Each replay slot's console address as its viewer opens it, in slot order: under the lab's one
    address with a proxy, else its own port (one a slot from ``replay_port``)."""
    if lab.proxy_port:
        return public_replay_urls(lab)
    return [f"http://{console_host}:{port}" for port in replay_ports(lab)]


def replay_slots(lab: Lab, console_host: str = "127.0.0.1") -> list[tuple[int, str]]:
    """Each replay slot's (port its console binds to, address its viewer opens), in slot order."""
    return list(zip(replay_ports(lab), replay_urls(lab, console_host)))


def replay_dir(lab: Lab) -> Path:
    """Where the replay service keeps the recordings it replays (fetched from the rigs' recorders)."""
    return lab.data / "replays"


def lobby_argv(lab: Lab, consoles: dict[str, str], host: str, port: int | None = None) -> list[str]:
    """``python -m app.lobby``'s arguments for ``lab``: its rigs and their consoles, the lab router, the
    access file (the lobby signs in as the ``lobby``) and its address. Its replays are the replay
    service's (``helilab replays``), which it asks over the bus."""
    out = ["--connect", lab.endpoint_of(lab.lobby), "--lab-config", str(lab.access), "--host", host,
           "--port", str(lab.lobby_port if port is None else port), "--title", lab.name]
    for rig, url in consoles.items():
        out += ["--rig", f"{rig}={url}"]
    if lab.proxy_port:
        out += ["--public-origin", lab.public_url]          # its page comes through the proxy
    return out


def demo_lab_file(rigs: int, data: Path, listen: str, lobby_port: int = 8080, console_port: int = 8081,
                  settings: Mapping[str, float | int | bool] | None = None) -> Path:
    """Write the lab file of a lab on this machine alone (one host, one router, ``rigs`` simulated
    rigs ``rig1`` … ``rigN``) into ``data`` and return its path. ``settings``: more ``[lab]``
    entries (the lease settings, the proxy's port), checked with the rest when the file loads."""
    if not 1 <= rigs <= 64:
        raise ValueError(f"--rigs must be 1..64, got {rigs}")
    known = {e.name for e in TABLES["lab"][1]}
    extra = ""
    for key, value in (settings or {}).items():
        if key not in known or isinstance(value, str):
            raise ValueError(f"{key!r} is no [lab] entry a demo lab takes")
        extra += f"{key} = {str(value).lower() if isinstance(value, bool) else repr(value)}\n"
    rows = "".join(f'\n[[rigs]]\nname = "rig{i}"\nhost = "local"\n' for i in range(1, rigs + 1))
    text = (f'# made by helilab lab up --rigs {rigs}\n[lab]\nname = "demo"\nlobby = "local"\n'
            f'lobby_port = {lobby_port}\nconsole_port = {console_port}\ndata = "."\n{extra}\n'
            f'[[hosts]]\nname = "local"\naddress = "127.0.0.1"\n\n'
            f'[[routers]]\nhost = "local"\nlisten = ["{listen}"]\n{rows}')
    data.mkdir(parents=True, exist_ok=True)
    path = data / "lab.toml"
    path.write_text(text)
    return path
