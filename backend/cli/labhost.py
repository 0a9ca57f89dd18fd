"""One host of a lab: start the parts the plan puts there, keep them running (a part that stops is
started again, :mod:`backend.launch.supervise`), print where each page is
once it serves, and stop them all on Ctrl-C, every backend first (0 V on the motors), the router last.

Used by ``helilab lab up`` and ``helilab lab node`` (:mod:`backend.cli.labnet`).
"""

from __future__ import annotations

import logging
import signal
import socket
import threading
import time
from pathlib import Path

from backend.launch.processes import child_argv, child_env, serving, stop_child
from backend.launch.supervise import Supervisor

log = logging.getLogger("backend.cli")


class _Stop:
    """Set by SIGINT or SIGTERM. The handler only assigns a flag: a ``threading.Event`` set from a
    signal handler can deadlock on its own lock when the signal lands inside the main thread's
    ``wait`` (seen here on a loaded machine: the lab hung after its children had stopped)."""

    def __init__(self) -> None:
        self.flag = False
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._set)

    def _set(self, *_: object) -> None:
        self.flag = True

    def is_set(self) -> bool:
        return self.flag

    def wait(self, seconds: float) -> bool:
        end = time.monotonic() + seconds
        while not self.flag and time.monotonic() < end:
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))
        return self.flag


def stop_event() -> _Stop:
    return _Stop()


def _access(lab, create: bool):
    """The lab's access file: made with fresh credentials where the lab router runs, else copied there."""
    from backend.access.acl import LabAccess
    from backend.access.fields import FieldError

    rigs = tuple(r.name for r in lab.rigs)
    if not lab.access.exists():
        if not create:
            raise FieldError("access", f"{lab.access} is missing: copy it from the lab router's host "
                             f"({lab.lobby}), where helilab lab node makes it")
        return LabAccess.create(lab.access, rigs)
    access = LabAccess.load(lab.access)
    if access.rigs != rigs:
        if create and _owns_access(lab):
            return LabAccess.create(lab.access, rigs)
        raise FieldError("access", f"{lab.access} is for rigs {', '.join(access.rigs)}, the lab file has "
                         f"{', '.join(rigs)}: make it anew (helilab lab-config {lab.access} --force "
                         + " ".join(f"--rig {r}" for r in rigs) + ") and copy it to every host")
    return access


def _owns_access(lab) -> bool:
    """A demo lab (``lab up --rigs N``) owns its access file: a different number of rigs remakes it."""
    return lab.name == "demo" and lab.path is not None and lab.path.parent == lab.data


def _listening(endpoint: str) -> bool:
    hostport = endpoint.split("/", 1)[1].split("#", 1)[0]
    host, port = hostport.rsplit(":", 1)
    with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
        s.settimeout(0.3)
        return s.connect_ex((host.strip("[]"), int(port))) == 0


def start_lobby(lab, parts) -> str:
    """The lobby's address when this host runs it (the plan starts it with the consoles), else ""."""
    return next((p.public or p.url for p in parts if p.name == "lobby"), "")


def _proxy_up(lab) -> bool:
    """The lab's proxy accepts connections (on its own address, else on loopback)."""
    from backend.lab.proxy import listen_address

    host, port = listen_address(lab)
    return _listening(f"tcp/{host or '127.0.0.1'}:{port}")


def _ensure_admin(db_path: Path) -> None:
    """A first admin account, its password printed once, so that the lab can be signed in to."""
    import secrets

    from backend.access.db import LabDB

    db = LabDB(db_path)
    try:
        if not any(u["role"] == "admin" for u in db.users()):
            password = secrets.token_urlsafe(12)
            db.add_user("admin", "admin", password=password)
            db.audit("cli", "", "user_added", {"name": "admin", "role": "admin"})
            print(f"helilab lab: first start: account admin, password {password} "
                  "(change it with helilab users passwd admin)", flush=True)
    finally:
        db.close()


def run_host(lab, host: str, console_host: str, log_level: str) -> int:
    """Start what ``host`` runs for the lab, supervise it, and stop it all on Ctrl-C (backends first)."""
    parts = _prepare(lab, host, console_host)
    py = child_argv("helilab", log_level=log_level)
    env = child_env()
    stop = stop_event()
    sup = Supervisor()
    log.info("lab %r, host %s: %s", lab.name, host, ", ".join(p.name for p in parts))
    t0 = time.monotonic()
    try:
        if not _start_stages(lab, host, parts, py, env, stop, sup):
            return 1
        _supervise(lab, host, start_lobby(lab, parts), sup, stop, t0)
    finally:
        _stop_all(sup.running())
    return 0


def _prepare(lab, host: str, console_host: str) -> list:
    """The parts ``host`` runs, once what they need is there: the data folder, caddy when the host
    proxies, the access file (and on the lobby's host the first admin)."""
    from backend.lab.plan import host_parts

    assert lab.path is not None
    lab.data.mkdir(parents=True, exist_ok=True)
    parts = host_parts(lab, host, lab.path, console_host)
    if any(p.name == "proxy" for p in parts):
        from backend.lab.proxy import find_caddy

        find_caddy()                    # no caddy: said before anything starts
    _access(lab, create=host == lab.lobby)
    if host == lab.lobby and lab.rigs:
        _ensure_admin(lab.data / "lab.db")
    return parts


def _start_stages(lab, host: str, parts: list, py: list[str], env: dict, stop: _Stop, sup: Supervisor) -> bool:
    """Start ``parts`` stage by stage under ``sup`` (each child tagged with its part), waiting after
    the router's stage until it listens; False when it did not start."""
    from backend.lab.plan import ROUTER

    for stage in sorted({p.stage for p in parts}):
        for part in (p for p in parts if p.stage == stage):
            sup.start(part.name, [*py, *part.argv], env, tag=part)
        if stage == ROUTER:
            ep = lab.routers[host].listen[0]
            deadline = time.monotonic() + 90          # a loaded machine starts Python slowly
            while not _listening(lab.endpoint_of(host)) and not stop.is_set():
                if time.monotonic() > deadline or sup.children[0].proc.poll() is not None:
                    log.error("the router did not start on %s", ep)
                    return False
                time.sleep(0.1)
    return True


def _supervise(lab, host: str, lobby: str, sup: Supervisor, stop: _Stop, t0: float) -> None:
    """Until Ctrl-C: start again each part that stops (said in the log, reaped), print each page once
    it serves, and say when the lab is ready (started at ``t0``; ``lobby``: its address on this
    host, or "")."""
    waiting = {c.tag.name: c.tag for c in sup.children if c.tag.url}
    while not stop.wait(0.3):
        sup.check()
        for name, part in list(waiting.items()):
            if serving(part.url) and (not part.public or _proxy_up(lab)):
                del waiting[name]
                url = part.public or part.url
                print(f"helilab lab: rig {part.rig}: console at {url}" if part.rig else
                      f"helilab lab: the lobby (every rig, sign in) at {url}", flush=True)
                if not waiting:
                    log.info("the lab is ready after %.1f s: %d rigs%s (Ctrl-C stops everything, motors at "
                             "0 V first)", time.monotonic() - t0, len(lab.rigs_on(host)) or len(lab.rigs),
                             f"; the lobby at {lobby}" if lobby else "")


def _stop_all(procs: list[tuple]) -> None:
    """SIGINT to every backend (0 V on the motors), then the consoles and services, the routers last;
    each group is waited for before the next."""
    from backend.lab.plan import BACKEND, CONSOLE, ROUTER, SERVICE

    for stages in ((BACKEND,), (CONSOLE, SERVICE), (ROUTER,)):
        group = [proc for part, proc in procs if part.stage in stages]
        for proc in group:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in group:
            stop_child(proc)
