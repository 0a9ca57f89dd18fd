"""The console process's browsers: their consoles by client id, the gates of those still signing
in, the pages refused a replay, and what the lease authority is told of them."""

from __future__ import annotations

import itertools
import logging
import os
import threading
from typing import Any

from app.console.client import ClientConsole
from app.web.signin import Gate

log = logging.getLogger(__name__)

MAX_REPORTED = 50        # users whose browsers are reported each time (the operator and the queue's head)


class Consoles:
    """The signed-in browsers' consoles by client id (and the gates of those still signing in, and
    the pages refused a replay). ``leases``: the rig has a lease authority to tell of browsers
    (a replay has none)."""

    def __init__(self, leases: bool = True) -> None:
        self._lock = threading.Lock()
        self._by_id: dict[int, ClientConsole] = {}
        self._present: set[int] = set()
        self._refused: dict[int, list[Any]] = {}
        self.gates: dict[int, Gate] = {}
        self.leases = leases
        # every browsers report carries this console's name and a rising number: one that arrives
        # late (the pool's threads race, a retry) changes nothing at the lease authority
        self.source = f"console-{os.getpid()}-{id(self) & 0xffff:x}"
        self._seq = itertools.count(1)

    def refuse(self, client_id: int, handles: list[Any]) -> None:
        """``client_id``'s page was refused the console; ``handles``: what it shows instead (kept only
        while the page is connected)."""
        with self._lock:
            if client_id in self._present:
                self._refused[client_id] = handles

    def unrefuse(self, client_id: int) -> None:
        """Take a refused page's notice down (it signed out, or left)."""
        with self._lock:
            handles = self._refused.pop(client_id, [])
        for h in handles:
            try:
                h.remove()
            except Exception:          # noqa: BLE001: the browser left meanwhile
                log.debug("a refusal's handle was gone")

    def watching(self) -> int:
        """The browsers in this console (signed in and admitted): a page left at the sign-in form, or
        refused, keeps no replay running."""
        with self._lock:
            return len(self._by_id)

    def recheck_sessions(self, link: Any, pool: Any) -> None:
        """Ask the lease authority whether each signed-in browser's session still holds (pool threads):
        a replay's requests go to no lease authority, so a sign-out in another page of the lab, or a
        session ended, is noticed here, every few seconds, and that page goes back to the form."""
        for console in self.all():
            if console.account is not None and console.link.on_expired is not None and not console.closed:
                pool.submit(_still_signed_in, link, console)

    def connected(self, client_id: int) -> None:
        """``client_id``'s page connected (it may sign in and get a console from now on)."""
        with self._lock:
            self._present.add(client_id)

    def add(self, client_id: int, console: ClientConsole) -> bool:
        """Keep ``console`` for ``client_id``; False when that page left meanwhile."""
        with self._lock:
            if client_id not in self._present:
                return False
            self._by_id[client_id] = console
            return True

    def pop(self, client_id: int, gone: bool = False) -> ClientConsole | None:
        """Take ``client_id``'s console out (``gone``: the page itself left)."""
        with self._lock:
            if gone:
                self._present.discard(client_id)
                self._refused.pop(client_id, None)
            return self._by_id.pop(client_id, None)

    def all(self) -> list[ClientConsole]:
        """Every signed-in browser's console, now."""
        with self._lock:
            return list(self._by_id.values())

    def of(self, name: str) -> list[ClientConsole]:
        """The consoles of the user ``name``."""
        return [c for c in self.all() if c.account is not None and c.account.name == name]

    def report_browsers(self, console: ClientConsole, wait: bool = False) -> None:
        """Tell the lease authority how many browsers this console's user has open here (``do: browsers``),
        with the token of the browser that came or went; ``wait``: on this thread, answered."""
        if console.account is not None and self.leases:
            report = self.presence(console.account.name)
            if wait:
                console.link.ask("browsers", **report)
            else:
                console.link.report("browsers", report)

    def presence(self, name: str) -> dict[str, Any]:
        """The ``browsers`` report of ``name`` now: their pages here, this console, the next number."""
        with self._lock:                 # the count and its number together: a later number, a newer count
            count = sum(1 for c in self._by_id.values() if c.account is not None and c.account.name == name)
            return {"count": count, "source": self.source, "seq": next(self._seq)}

    def report_operator_browsers(self, lease: dict) -> None:
        """Every few seconds, the browsers of the operator and of everyone queued (a lost message must
        not end a lease, and the lease authority forgets a presence that is not repeated)."""
        if not self.leases:
            return
        op = lease.get("operator") if lease.get("state") == "leased" else None
        queue = lease.get("queue") if isinstance(lease.get("queue"), list) else []
        names = [n for n in [op, *queue] if isinstance(n, str) and n][:MAX_REPORTED]
        for name in dict.fromkeys(names):
            mine = [c for c in self.of(name) if not c.closed]
            if mine:
                mine[0].link.report("browsers", self.presence(name))


def _still_signed_in(link: Any, console: ClientConsole) -> None:
    """``console``'s session, asked of the lease authority through the rig ``link`` (``resume``
    changes nothing there); a session it no longer knows ends the page's console."""
    account = console.account
    if account is None or console.closed:
        return
    reply = link.signin({"resume": account.token, "client": "replay console"})
    if not reply.get("ok") and (reply.get("error") or {}).get("code") == "token" and console.link.on_expired:
        console.link.on_expired()
