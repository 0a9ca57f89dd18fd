"""``python -m app.lobby`` (what ``helilab lobby`` runs): one page for the whole lab.

A browser first gets the sign-in form and nothing else (:class:`~app.web.signin.Gate`, through the
lease authority, which serves every rig of the lab); once signed in, a card per rig with its
live state (:mod:`app.lobby.state`), the filters, the queue buttons and the link to the rig's
own console, for teaching assistants the overview of every rig with Kill, Kill all and the
lease actions, and the lab's recordings (:mod:`app.lobby.page`), each of which may be replayed
in a console of its own by the lab's replay service, which the lobby asks (:mod:`app.lobby.replays`).
The lobby talks to the lab only over the bus, as the ``lobby`` identity, and starts no process.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import viser
import zenoh

from app.web import origin
from app.web.delivery import Delivery, install
from app.lobby.page import LobbyPage
from app.lobby.state import LabWatch
from app.lobby.replays import ReplayDesk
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


class Lobby:
    """The lobby's pages of one process: a sign-in gate per browser, a :class:`LobbyPage` once signed
    in, every page drawn by :meth:`frame`. Built on a bus ``session`` for the rigs ``consoles``
    (rig -> console URL); the viser server calls :meth:`on_connect` and :meth:`on_disconnect`, the
    lobby's loop :meth:`frame` (a test drives both without a browser)."""

    def __init__(self, session: zenoh.Session, consoles: dict[str, str]) -> None:
        if not 1 <= len(consoles) <= MAX_RIGS:
            raise ValueError(f"a lobby shows 1..{MAX_RIGS} rigs, got {len(consoles)}")
        self.rigs = list(consoles)
        self.watch = LabWatch(session, consoles)
        self.lab = LabLink(session, self.watch, self.rigs)
        self.replays = ReplayDesk(session)
        self.pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="helilab-lobby")
        self.pages: dict[int, LobbyPage] = {}
        self.gates: dict[int, Gate] = {}
        self._lock = threading.Lock()

    def on_connect(self, client: viser.ClientHandle) -> None:
        """A browser came: the sign-in form first (the lease authority answers on the pool)."""
        gate = Gate(client, self.lab, self.pool, enter=lambda acc: self.enter(client, acc),
                    leave=lambda: self.leave(client))
        with self._lock:
            self.gates[client.client_id] = gate
        self.pool.submit(gate.start)

    def enter(self, client: viser.ClientHandle, account: Account) -> None:
        """The browser signed in: its lobby page (none if it left meanwhile)."""
        gate = self.gates.get(client.client_id)
        if gate is None:
            return
        page = LobbyPage(client, account, self.lab, self.pool, self.rigs, sign_out=gate.sign_out,
                         replays=self.replays)
        with self._lock:
            if client.client_id in self.gates:
                self.pages[client.client_id] = page
                return
        page.close()

    def leave(self, client: viser.ClientHandle) -> None:
        """The browser signed out: its page goes, the sign-in form comes back."""
        with self._lock:
            page = self.pages.pop(client.client_id, None)
        if page is not None:
            page.close()

    def on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            gate = self.gates.pop(client.client_id, None)
            page = self.pages.pop(client.client_id, None)
        if gate is not None:
            gate.closed = True
        if page is not None:
            page.closed = True

    def frame(self, now: float | None = None) -> int:
        """Draw every signed-in page once (the lobby's loop); how many were drawn. Asks the replay
        service for its slots once a second, never waiting for the answer."""
        self.replays.poll(now)
        with self._lock:
            current = list(self.pages.values())
        if not current:
            return 0
        views = self.watch.snapshot()
        audit = (self.watch.audit_seq, self.watch.audit_entries())
        drawn = 0
        for page in current:
            try:
                page.refresh(views, audit)
                drawn += 1
            except Exception:            # one page's trouble never stops the others
                log.exception("a lobby page could not be drawn")
        return drawn

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.replays.close()
        self.watch.close()


def run_lobby(consoles: dict[str, str], connect: list[str], host: str, port: int, auth: tuple[str, str] | None,
              title: str = "lab", public_origins: tuple[str, ...] = (), stop: threading.Event | None = None) -> int:
    """Serve the lobby of the rigs ``consoles`` (rig -> console URL) until SIGINT/SIGTERM or ``stop``."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: set_from_handler(stop))
    with open_session("client", [], connect, auth) as session:
        lobby = Lobby(session, consoles)
        origin.install(origin.allowed_origins(host, port, public_origins))
        server = viser.ViserServer(host=host, port=port, label=f"helilab lobby · {title}", verbose=False)
        install(server)                  # the pool's and the frame's handle changes wake the pages on the loop
        delivery, checked = Delivery(server), 0.0
        server.gui.configure_theme(control_width="large", dark_mode=False, control_layout="fixed")
        server.on_client_connect(lobby.on_connect)
        server.on_client_disconnect(lobby.on_disconnect)
        log.info("lobby of %d rigs (%s) at http://%s:%d", len(lobby.rigs), ", ".join(lobby.rigs), host,
                 server.get_port())
        try:
            while not stop.is_set():
                t0 = time.monotonic()
                lobby.frame(t0)
                if t0 - checked >= 1.0:       # a page whose messages stopped leaving: woken, then closed
                    delivery.check(t0)
                    checked = t0
                stop.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - t0)))
        finally:
            stop.set()
            lobby.close()
            server.stop()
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="helilab lobby", description="one page for the whole lab")
    ap.add_argument("--rig", action="append", type=rig_url, required=True, metavar="NAME=URL",
                    help="a rig of the lab and its console's address (repeatable, in card order)")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--title", default="lab")
    ap.add_argument("--lab-config", default=None, help="the lab's access file: sign in as the lobby")
    ap.add_argument("--public-origin", action="append", default=[], metavar="URL")
    ap.add_argument("--log-level", choices=LEVELS, default="info")
    args = ap.parse_args(argv)
    configure_logging("lobby", args.log_level)
    die_with_parent()

    def serve() -> int:
        auth = None
        if args.lab_config:
            from backend.access.acl import LabAccess

            auth = LabAccess.load(args.lab_config).credentials("lobby")
        return run_lobby(dict(args.rig), args.connect, args.host, args.port, auth, args.title[:60],
                         tuple(args.public_origin))

    return run_reporting("lobby", serve)


if __name__ == "__main__":
    sys.exit(main())
