"""``python -m app.lobby`` (what ``helilab lobby`` runs): one page for the whole lab.

A browser first gets the sign-in form and nothing else (:class:`~app.signin.Gate`, through the
lease authority, which serves every rig of the lab); once signed in, a card per rig with its
live state (:mod:`app.lobby_state`), the filters, the queue buttons and the link to the rig's
own console, for teaching assistants the overview of every rig with Kill, Kill all and the
lease actions, and the lab's recordings (:mod:`app.lobby_page`), each of which may be replayed
in a console of its own (:mod:`app.replays`, its replays the lobby's child processes). The
lobby talks to the lab only over the bus, as the ``console`` identity.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import viser
import zenoh

from app.web import origin
from app.lobby.page import LobbyPage
from app.lobby.state import LabWatch
from app.lobby.replays import MAX_SLOTS, ReplaySettings, ReplaySlots
from app.web.roles import Account
from app.web.signin import Gate
from backend.bus import keys
from backend.bus.logs import LEVELS, configure_logging
from backend.bus.messages import encoding, to_json
from backend.bus.replies import LabError, ask, error_reply
from backend.bus.session import open_session
from backend.launch.processes import die_with_parent, run_reporting, set_from_handler

log = logging.getLogger(__name__)

FRAME_HZ = 4.0               # cards redrawn 4 times a second: an offline rig shows within 0.25 s of its token
MAX_RIGS = 64
SIGNIN_TIMEOUT_S = 30.0      # the lease authority may be busy (a hash each sign-in) on a loaded lab machine


class LabLink:
    """The lobby's requests to the lab: sign-in and lease requests to the lease authority, kills."""

    def __init__(self, session: zenoh.Session, watch: LabWatch, rigs: list[str]) -> None:
        self.session, self.watch, self.rigs = session, watch, rigs

    def _query(self, key: str, body: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
        """The lease authority's answer, or its refusal as the bus's one error reply (never raises)."""
        try:
            return ask(self.session, key, body, timeout, "the lease authority")
        except LabError as exc:
            if exc.code in ("timeout", "reply"):
                log.warning("%s: %s", key, exc.message)
            return error_reply(exc)

    def signin(self, body: dict[str, Any]) -> dict[str, Any]:
        """Sign in (or resume, or sign out) through the lease authority, at the lab's first rig."""
        return self._query(keys.RigKeys(self.rigs[0]).key("access/signin"), body, timeout=SIGNIN_TIMEOUT_S)

    def request(self, rig: str, token: str, do: str, **extra: Any) -> dict[str, Any]:
        if rig not in self.rigs:
            return error_reply(LabError("no such rig in this lab", code="malformed"))
        return self._query(keys.RigKeys(rig).key("access/request"), {"token": token, "do": do, **extra})

    def kill(self, rig: str) -> None:
        """``cmd/kill`` straight to the rig (a kill needs no lease epoch; it latches 0 V until Arm)."""
        if rig in self.rigs:
            self.session.put(keys.RigKeys(rig).kill, to_json({}), encoding=encoding("json", "Kill"))

    def queue_of(self, rig: str) -> list[str]:
        return self.watch.view(rig).queue


def run_lobby(consoles: dict[str, str], connect: list[str], host: str, port: int, auth: tuple[str, str] | None,
              title: str = "lab", public_origins: tuple[str, ...] = (),
              stop: threading.Event | None = None, replays: ReplaySlots | None = None) -> int:
    """Serve the lobby of the rigs ``consoles`` (rig -> console URL) until SIGINT/SIGTERM or ``stop``;
    ``replays``: its replay slots (None: no Replay button), every replay stopped when the lobby stops."""
    if not 1 <= len(consoles) <= MAX_RIGS:
        raise ValueError(f"a lobby shows 1..{MAX_RIGS} rigs, got {len(consoles)}")
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: set_from_handler(stop))
    rigs = list(consoles)
    with open_session("client", [], connect, auth) as session:
        watch = LabWatch(session, consoles)
        lab = LabLink(session, watch, rigs)
        origin.install(origin.allowed_origins(host, port, public_origins))
        server = viser.ViserServer(host=host, port=port, label=f"helilab lobby · {title}", verbose=False)
        server.gui.configure_theme(control_width="large", dark_mode=False, control_layout="fixed")
        pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="helilab-lobby")
        pages: dict[int, LobbyPage] = {}
        gates: dict[int, Gate] = {}
        lock = threading.Lock()

        def enter(client: viser.ClientHandle, account: Account) -> None:
            gate = gates.get(client.client_id)
            if gate is None:
                return                                  # the browser left meanwhile
            page = LobbyPage(client, account, lab, pool, rigs, sign_out=gate.sign_out, replays=replays)
            with lock:
                if client.client_id in gates:
                    pages[client.client_id] = page
                    return
            page.close()

        def leave(client: viser.ClientHandle) -> None:
            with lock:
                page = pages.pop(client.client_id, None)
            if page is not None:
                page.close()

        def on_connect(client: viser.ClientHandle) -> None:
            gate = Gate(client, lab, pool, enter=lambda acc: enter(client, acc), leave=lambda: leave(client))
            with lock:
                gates[client.client_id] = gate
            pool.submit(gate.start)

        def on_disconnect(client: viser.ClientHandle) -> None:
            with lock:
                gate = gates.pop(client.client_id, None)
                page = pages.pop(client.client_id, None)
            if gate is not None:
                gate.closed = True
            if page is not None:
                page.closed = True

        server.on_client_connect(on_connect)
        server.on_client_disconnect(on_disconnect)
        log.info("lobby of %d rigs (%s) at http://%s:%d", len(rigs), ", ".join(rigs), host, server.get_port())
        reaped = 0.0
        try:
            while not stop.is_set():
                t0 = time.monotonic()
                if replays is not None and t0 - reaped >= 1.0:
                    reaped = t0
                    replays.reap()
                with lock:
                    current = list(pages.values())
                if current:
                    views = watch.snapshot()
                    audit = (watch.audit_seq, watch.audit_entries())
                    for page in current:
                        try:
                            page.refresh(views, audit)
                        except Exception:            # one page's trouble never stops the others
                            log.exception("a lobby page could not be drawn")
                stop.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - t0)))
        finally:
            stop.set()
            pool.shutdown(wait=False, cancel_futures=True)
            if replays is not None:
                replays.close()
            server.stop()
            watch.close()
    return 0


def rig_url(text: str) -> tuple[str, str]:
    """``NAME=URL`` of one rig and its console (argparse type)."""
    from backend.bus.keys import rig_key

    name, sep, url = text.partition("=")
    if not sep or not url.startswith(("http://", "https://")) or len(text) > 500:
        raise argparse.ArgumentTypeError(f"a rig as NAME=http://HOST:PORT, got {text[:60]!r}")
    try:
        return rig_key(name), url
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def replay_slot(text: str) -> tuple[int, str]:
    """``PORT=URL`` of one replay slot: the port its console binds to, the address users open (argparse type)."""
    port, sep, url = text.partition("=")
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535 or len(text) > 500 \
            or not url.startswith(("http://", "https://")) or any(c in url for c in "\"'<> "):
        raise argparse.ArgumentTypeError(f"a replay slot as PORT=http://HOST:PORT, got {text[:60]!r}")
    return int(port), url


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="helilab lobby", description="one page for the whole lab")
    ap.add_argument("--rig", action="append", type=rig_url, required=True, metavar="NAME=URL",
                    help="a rig of the lab and its console's address (repeatable, in card order)")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--title", default="lab")
    ap.add_argument("--lab-config", default=None, help="the lab's access file: sign in as the console")
    ap.add_argument("--public-origin", action="append", default=[], metavar="URL")
    ap.add_argument("--replay-slot", action="append", type=replay_slot, default=[], metavar="PORT=URL",
                    help=f"a replay slot: its console's port and address (repeatable, at most {MAX_SLOTS})")
    ap.add_argument("--replay-dir", default=None, metavar="DIR", help="the lobby's folder for the recordings it replays")
    ap.add_argument("--replay-idle", type=float, default=120.0, metavar="S",
                    help="a replay stops once nobody has had its console open for S seconds")
    ap.add_argument("--log-level", choices=LEVELS, default="info")
    args = ap.parse_args(argv)
    if len(args.replay_slot) > MAX_SLOTS or (args.replay_slot and not args.replay_dir):
        ap.error(f"at most {MAX_SLOTS} --replay-slot, and they need --replay-dir")
    if not 5.0 <= args.replay_idle <= 86400.0:
        ap.error(f"--replay-idle must be 5..86400 s, got {args.replay_idle:g}")
    configure_logging("lobby", args.log_level)
    die_with_parent()

    def serve() -> int:
        auth = None
        if args.lab_config:
            from backend.access.acl import LabAccess

            auth = LabAccess.load(args.lab_config).credentials("console")
        replays = None
        if args.replay_slot:
            replays = ReplaySlots(args.replay_slot, Path(args.replay_dir), ReplaySettings(
                tuple(args.connect), args.lab_config, args.host, args.replay_idle, args.log_level,
                tuple(args.public_origin)))
        return run_lobby(dict(args.rig), args.connect, args.host, args.port, auth, args.title[:60],
                         tuple(args.public_origin), replays=replays)

    return run_reporting("lobby", serve)


if __name__ == "__main__":
    sys.exit(main())
