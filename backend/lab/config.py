"""The lab file (``lab.toml``): a lab's rigs, hosts, routers and their links, its lobby and data folder.

:func:`check_lab` reads a file and returns every problem it finds, one message each, naming
the line and the entry (``lab.toml:12: rigs[1].plant: must be one of sim, zenoh, hil``);
:func:`load_lab` returns the :class:`Lab` or raises :class:`LabFileError` with all of them.
Entries are checked against :data:`backend.lab.schema.TABLES`; then the relations: names
unique, every host, router and link end known, a router on every host that runs a rig, listen
endpoints on their own host's address, the routers' links a tree (no loop, no router cut
off) rooted at the lobby's router, the lab router, the lab router's host's pages each on a port of
its own (lobby, consoles, replay slots, proxy) and the proxy's entries only with a proxy.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from backend.lab.schema import MAX_ROWS, REQUIRED, TABLES, check_value, endpoint_host

MAX_FILE_BYTES = 1 << 20
LEASE_ENTRIES = ("slot_min", "idle_s", "grace_s", "claim_s")
WILDCARDS = ("0.0.0.0", "::")


@dataclass(frozen=True)
class Host:
    name: str
    address: str


@dataclass(frozen=True)
class Router:
    host: str
    listen: tuple[str, ...]


@dataclass(frozen=True)
class Link:
    source: str                    # the router (by host) that connects and signs in
    target: str
    endpoint: str


@dataclass(frozen=True)
class Rig:
    name: str
    host: str
    rig: str                       # bundled rig name or rig file path (resolved)
    plant: str
    hil_emulator: bool


@dataclass(frozen=True)
class Lab:
    """A checked lab file; paths are resolved against the lab file's folder."""

    name: str
    lobby: str
    lobby_port: int
    console_port: int
    data: Path
    access: Path
    link_lease_s: float
    link_grace_s: float
    slot_min: float                # the lease authority's settings
    idle_s: float
    grace_s: float
    claim_s: float
    proxy_port: int                # Caddy's port on the lab router's host, 0: none
    proxy_tls: bool
    public_url: str                # the lab's one address with a proxy ("" without), no trailing /
    hosts: dict[str, Host]
    routers: dict[str, Router]
    links: tuple[Link, ...]
    rigs: tuple[Rig, ...]
    path: Path | None = None
    replay_port: int = 0             # the first replay slot's port (resolved: never 0)
    replays: int = 0                 # replay slots
    replay_idle_s: float = 120.0

    def rigs_on(self, host: str) -> tuple[Rig, ...]:
        return tuple(r for r in self.rigs if r.host == host)

    def uplinks(self, host: str) -> tuple[Link, ...]:
        """The links the router on ``host`` opens (it connects and signs in)."""
        return tuple(ln for ln in self.links if ln.source == host)

    def endpoint_of(self, host: str) -> str:
        """Where a process on ``host`` connects: its own router's first endpoint (a wildcard as loopback)."""
        ep = self.routers[host].listen[0]
        h = endpoint_host(ep)
        return ep.replace(h, "127.0.0.1" if h == "0.0.0.0" else "::1", 1) if h in WILDCARDS else ep


@dataclass
class Problem:
    line: int | None
    where: str
    message: str

    def text(self, path: str) -> str:
        return f"{path}:{self.line}: {self.where}: {self.message}" if self.line else f"{path}: {self.where}: {self.message}"


class LabFileError(ValueError):
    """A lab file with problems; ``problems`` holds one message each."""

    user_facing = True

    def __init__(self, problems: list[str]) -> None:
        super().__init__("; ".join(problems) if len(problems) < 4 else
                         f"{len(problems)} problems, the first: " + "; ".join(problems[:3]))
        self.problems = problems


class _Lines:
    """Line numbers of tables and entries in the file's text (tomllib gives none)."""

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()

    def table(self, name: str, index: int | None) -> int | None:
        pat = re.compile(rf"^\s*\[\[\s*{re.escape(name)}\s*\]\]" if index is not None else rf"^\s*\[\s*{re.escape(name)}\s*\]")
        seen = -1
        for n, line in enumerate(self.lines, start=1):
            if pat.match(line):
                seen += 1
                if index is None or seen == index:
                    return n
        return None

    def entry(self, name: str, index: int | None, key: str) -> int | None:
        start = self.table(name, index)
        if start is None:
            return None
        pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
        for n in range(start, len(self.lines)):          # the lines after the table's header
            if self.lines[n].lstrip().startswith("["):
                break
            if pat.match(self.lines[n]):
                return n + 1
        return start


def _parse_rows(data: dict[str, Any], lines: _Lines, problems: list[Problem]) -> dict[str, list[dict[str, Any]]]:
    """Every table's rows with defaults filled in; a row with a bad entry keeps its default there."""
    out: dict[str, list[dict[str, Any]]] = {}
    for key in data:
        if key not in TABLES:
            problems.append(Problem(lines.table(key, None) or lines.table(key, 0), str(key)[:60],
                                    f"unknown table; a lab file has {', '.join(TABLES)}"))
    for tname, (many, entries) in TABLES.items():
        raw = data.get(tname, [] if many else {})
        if many and (not isinstance(raw, list) or not all(isinstance(r, dict) for r in raw)):
            problems.append(Problem(lines.table(tname, None), tname, f"must be an array of tables ([[{tname}]])"))
            raw = []
        if not many and not isinstance(raw, dict):
            problems.append(Problem(None, tname, f"must be a table ([{tname}])"))
            raw = {}
        if many and len(raw) > MAX_ROWS:
            problems.append(Problem(lines.table(tname, MAX_ROWS), tname, f"more than {MAX_ROWS} entries"))
            raw = raw[:MAX_ROWS]
        rows = []
        for i, row in enumerate(raw if many else [raw]):
            idx = i if many else None
            where = f"{tname}[{i}]" if many else tname
            known = {e.name for e in entries}
            for k in row:
                if k not in known:
                    problems.append(Problem(lines.entry(tname, idx, str(k)), f"{where}.{str(k)[:40]}",
                                            f"unknown entry; {tname} entries are {', '.join(sorted(known))}"))
            parsed: dict[str, Any] = {}
            for e in entries:
                if e.name not in row:
                    if e.default is REQUIRED:
                        problems.append(Problem(lines.table(tname, idx), f"{where}.{e.name}", f"missing ({e.doc})"))
                    parsed[e.name] = None if e.default is REQUIRED else e.default
                    continue
                why = check_value(e, row[e.name])
                if why:
                    problems.append(Problem(lines.entry(tname, idx, e.name), f"{where}.{e.name}", why))
                    parsed[e.name] = None if e.default is REQUIRED else e.default
                else:
                    parsed[e.name] = row[e.name]
            parsed["_line"] = lines.table(tname, idx)
            parsed["_lines"] = {e.name: lines.entry(tname, idx, e.name) for e in entries if e.name in row}
            rows.append(parsed)
        out[tname] = rows
    return out


def _at(row: dict, key: str) -> int | None:
    """The line of a row's entry, else of the row's table header."""
    return row["_lines"].get(key) or row["_line"]


def _unique(rows: list[dict], key: str, table: str, problems: list[Problem]) -> None:
    seen: dict[Any, int] = {}
    for i, r in enumerate(rows):
        v = r[key]
        if v is None:
            continue
        if v in seen:
            problems.append(Problem(_at(r, key), f"{table}[{i}].{key}", f"{v!r} again (first in {table}[{seen[v]}])"))
        else:
            seen[v] = i


def _relations(rows: dict[str, list[dict]], problems: list[Problem]) -> None:
    lab = rows["lab"][0]
    hosts = {h["name"]: h for h in rows["hosts"] if h["name"]}
    for t, key in (("hosts", "name"), ("routers", "host"), ("rigs", "name")):
        _unique(rows[t], key, t, problems)
    routers = {r["host"]: r for r in rows["routers"] if r["host"]}
    for i, r in enumerate(rows["routers"]):
        if r["host"] and r["host"] not in hosts:
            problems.append(Problem(_at(r, "host"), f"routers[{i}].host", f"no host {r['host']!r} in [[hosts]]"))
        elif r["host"] and r["listen"] and hosts[r["host"]]["address"]:
            addr = hosts[r["host"]]["address"]
            for ep in r["listen"]:
                if endpoint_host(ep) not in (addr, *WILDCARDS):
                    problems.append(Problem(_at(r, "listen"), f"routers[{i}].listen",
                                            f"{ep} is not on host {r['host']} ({addr})"))
    owner: dict[str, str] = {}
    for r in rows["routers"]:
        for ep in r["listen"] or ():
            if ep in owner:
                problems.append(Problem(_at(r, "listen"), f"routers (host {r['host']})", f"{ep} is listened on by "
                                        f"the router of {owner[ep]} too"))
            owner.setdefault(ep, str(r["host"]))
    if lab["lobby"] and lab["lobby"] not in routers:
        problems.append(Problem(None, "lab.lobby", f"no router on host {lab['lobby']!r}: the lobby's host "
                                "runs the lab router"))
    for i, rig in enumerate(rows["rigs"]):
        if rig["host"] and rig["host"] not in hosts:
            problems.append(Problem(_at(rig, "host"), f"rigs[{i}].host", f"no host {rig['host']!r} in [[hosts]]"))
        elif rig["host"] and rig["host"] not in routers:
            problems.append(Problem(_at(rig, "host"), f"rigs[{i}].host", f"host {rig['host']!r} has no router "
                                    "(each rig's backend talks to its own host's router)"))
        if rig["hil_emulator"] and rig["plant"] != "hil":
            problems.append(Problem(_at(rig, "hil_emulator"), f"rigs[{i}].hil_emulator", "only with plant = \"hil\""))
    _network(rows["links"], routers, lab["lobby"], problems)
    _ports(rows, problems)
    _replay_ports(lab, len(rows["rigs"]), problems)


def public_url(lab: dict, hosts: list[dict]) -> str:
    """The lab's one address: ``public_url`` as ``scheme://host[:port]``, by default the lobby host's
    address on ``proxy_port`` (https with ``proxy_tls``); "" without a proxy."""
    if not lab["proxy_port"]:
        return ""
    if lab["public_url"]:
        parts = urlsplit(lab["public_url"])
        scheme, host, port = parts.scheme, parts.hostname or "", parts.port
    else:
        scheme = "https" if lab["proxy_tls"] else "http"
        host = next(h["address"] for h in hosts if h["name"] == lab["lobby"])
        port = lab["proxy_port"]
    host = f"[{host}]" if ":" in host else host
    return f"{scheme}://{host}" + ("" if port in (None, {"http": 80, "https": 443}[scheme]) else f":{port}")


def _ports(rows: dict[str, list[dict]], problems: list[Problem]) -> None:
    """The lab router's host serves the lobby, one console a rig and the proxy, each on its own port."""
    lab = rows["lab"][0]
    n = len(rows["rigs"])
    first, last = lab["console_port"], lab["console_port"] + n - 1
    if n and last > 65535:
        problems.append(Problem(_at(lab, "console_port"), "lab.console_port", f"{n} rigs need ports {first}.."
                                f"{last}, past 65535"))
    for key in ("lobby_port", "proxy_port"):
        port = lab[key]
        if key == "proxy_port" and port and port == lab["lobby_port"]:
            problems.append(Problem(_at(lab, key), f"lab.{key}", f"{port} is the lobby's port (lobby_port)"))
        elif port and n and first <= port <= last:
            problems.append(Problem(_at(lab, key), f"lab.{key}", f"{port} is the console port of rig "
                                    f"{rows['rigs'][port - first]['name']!r} (console_port {first} and up, "
                                    "one a rig)"))
    if not lab["proxy_port"]:
        for key in ("proxy_tls", "public_url"):
            if key in lab["_lines"] and lab[key]:
                problems.append(Problem(_at(lab, key), f"lab.{key}", "only with a proxy: set proxy_port"))
    elif lab["proxy_tls"] and lab["public_url"].startswith("http://"):
        problems.append(Problem(_at(lab, "public_url"), "lab.public_url", "with proxy_tls Caddy serves https: "
                                "the address is https://..."))


def replay_first_port(replay_port: int, console_port: int, rigs: int) -> int:
    """The first replay slot's port: the lab file's ``replay_port``, or (0) the one after the consoles'."""
    return replay_port or console_port + rigs


def _replay_ports(lab: dict, rigs: int, problems: list[Problem]) -> None:
    """The replay slots' ports are ports of their own: not a console's, not the lobby's, all valid."""
    n = lab["replays"]
    if not n or not all(isinstance(lab[k], int) for k in ("replay_port", "console_port", "lobby_port")):
        return
    first = replay_first_port(lab["replay_port"], lab["console_port"], rigs)
    last = first + n - 1
    if not lab["replay_port"] and first - 1 > 65535:
        return                                   # the consoles pass 65535 already: said for console_port
    where = "lab.replay_port" if lab["replay_port"] else "lab.replays"
    line = _at(lab, "replay_port" if lab["replay_port"] else "replays" if "replays" in lab["_lines"] else "console_port")
    ports = f"the replay ports {first}..{last}" + ("" if lab["replay_port"] else " (right after the consoles)")
    if last > 65535:
        problems.append(Problem(line, where, f"{ports} go past 65535"))
    c0, c1 = lab["console_port"], lab["console_port"] + rigs - 1
    if rigs and first <= c1 and c0 <= last:
        problems.append(Problem(line, where, f"{ports} overlap the consoles' ports {c0}..{c1}"))
    if first <= lab["lobby_port"] <= last:
        problems.append(Problem(line, where, f"{ports} include the lobby's port {lab['lobby_port']}"))
    if isinstance(lab["proxy_port"], int) and first <= lab["proxy_port"] <= last:
        problems.append(Problem(line, where, f"{ports} include the proxy's port {lab['proxy_port']}"))


def _network(links: list[dict], routers: dict[str, dict], root: str | None, problems: list[Problem]) -> None:
    """Links join the routers into one tree rooted at the lab router: no loop, nobody cut off."""
    adj: dict[str, set[str]] = {h: set() for h in routers}
    pairs: dict[frozenset, int] = {}
    for i, ln in enumerate(links):
        a, b = ln["from"], ln["to"]
        bad = False
        for end, name in (("from", a), ("to", b)):
            if name and name not in routers:
                problems.append(Problem(_at(ln, end), f"links[{i}].{end}", f"no router on host {name!r}"))
                bad = True
        if not a or not b or bad:
            continue
        if a == b:
            problems.append(Problem(ln["_line"], f"links[{i}]", f"router {a!r} linked to itself"))
            continue
        pair = frozenset((a, b))
        if pair in pairs:
            problems.append(Problem(ln["_line"], f"links[{i}]", f"{a} and {b} are linked already (links[{pairs[pair]}])"))
            continue
        pairs[pair] = i
        if b in _reach(adj, a):
            problems.append(Problem(ln["_line"], f"links[{i}]", f"{a} -> {b} closes a loop: the lab's routers "
                                    "must form a tree (one path between any two)"))
            continue
        adj[a].add(b)
        adj[b].add(a)
        if not ln["endpoint"]:
            ln["endpoint"] = routers[b]["listen"][0] if routers[b]["listen"] else ""
    if root in routers:
        cut = sorted(set(routers) - _reach(adj, root))
        for h in cut:
            problems.append(Problem(routers[h]["_line"], f"routers (host {h})",
                                    f"not linked to the lab router on {root!r}: add a [[links]] from {h!r}"))


def _reach(adj: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for n in adj.get(todo.pop(), ()):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def _rig_files(rows: list[dict], base: Path, problems: list[Problem]) -> None:
    from plant.params import RigFileError, load_rig

    for i, r in enumerate(rows):
        if not r["rig"]:
            continue
        path = base / r["rig"] if Path(r["rig"]).suffix else r["rig"]
        try:
            load_rig(path)
        except RigFileError as exc:
            problems.append(Problem(_at(r, "rig"), f"rigs[{i}].rig", str(exc)))
            continue
        r["rig"] = str(path)


def check_lab(path: str | Path) -> tuple[Lab | None, list[Problem]]:
    """The lab described by the file, or None, and every problem found (empty when it is sound)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            return None, [Problem(None, "file", f"{size} bytes: a lab file is at most {MAX_FILE_BYTES} bytes")]
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        return None, [Problem(None, "file", f"cannot read it ({exc.strerror or exc})")]
    except UnicodeDecodeError as exc:
        return None, [Problem(None, "file", f"not UTF-8 text ({exc.reason} at byte {exc.start})")]
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        return None, [Problem(int(m.group(1)) if m else None, "toml", str(exc))]
    except RecursionError:
        return None, [Problem(None, "toml", "nested too deeply")]
    problems: list[Problem] = []
    lines = _Lines(text)
    rows = _parse_rows(data, lines, problems)
    _relations(rows, problems)
    _rig_files(rows["rigs"], path.resolve().parent, problems)
    if problems:
        return None, problems
    return _build(rows, path), []


def _build(rows: dict[str, list[dict]], path: Path) -> Lab:
    lab = rows["lab"][0]
    data = (path.resolve().parent / lab["data"]).resolve()
    return Lab(
        name=lab["name"], lobby=lab["lobby"], lobby_port=lab["lobby_port"], console_port=lab["console_port"],
        data=data, access=data / lab["access"], link_lease_s=float(lab["link_lease_s"]),
        link_grace_s=float(lab["link_grace_s"]),
        **{k: float(lab[k]) for k in LEASE_ENTRIES},
        proxy_port=lab["proxy_port"], proxy_tls=lab["proxy_tls"],
        public_url=public_url(lab, rows["hosts"]),
        hosts={h["name"]: Host(h["name"], h["address"]) for h in rows["hosts"]},
        routers={r["host"]: Router(r["host"], tuple(r["listen"])) for r in rows["routers"]},
        links=tuple(Link(ln["from"], ln["to"], ln["endpoint"]) for ln in rows["links"]),
        rigs=tuple(Rig(r["name"], r["host"], r["rig"], r["plant"], r["hil_emulator"]) for r in rows["rigs"]),
        path=path, replay_port=replay_first_port(lab["replay_port"], lab["console_port"], len(rows["rigs"])),
        replays=lab["replays"], replay_idle_s=float(lab["replay_idle_s"]))


def load_lab(path: str | Path) -> Lab:
    lab, problems = check_lab(path)
    if lab is None:
        raise LabFileError([p.text(str(path)) for p in problems])
    return lab
