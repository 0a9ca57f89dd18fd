"""A replay console's audience: who may watch it, what anyone else is told, and when it has been
left alone long enough to stop.

A replay is a recording of someone's session: started from the lobby, its console (``--viewer
NAME``) shows the recording only to that user and to the lab's staff (teaching assistants and
admins). Any other account that signs in is told whose replay it is and gets no console: no
rig state reaches its page. With ``--idle-exit S`` the console stops once no browser has had it
open for ``S`` seconds, counted from its start or from its last page closing; a refused page
does not count (it cannot keep a replay it may not watch running).
"""

from __future__ import annotations

import html
import time
from typing import Any, Callable

from app.web.roles import Account

MAX_VIEWER = 100


def may_watch(account: Account | None, viewer: str | None) -> bool:
    """Whether ``account`` may watch a replay owned by ``viewer`` (None: anyone's console)."""
    if viewer is None:
        return True
    return account is not None and (account.staff or account.name == viewer)


def refusal_html(viewer: str) -> str:
    """What a signed-in page that may not watch is shown instead of the console (the name escaped)."""
    return (f'<div class="helilab-refused" style="font:14px sans-serif">'
            f"<b>helilab</b>: this replay belongs to {html.escape(viewer[:MAX_VIEWER])}; only they and the "
            "teaching assistants may watch it.</div>")


def show_refusal(client: Any, account: Account, viewer: str, sign_out: Callable[[], None] | None,
                 pool: Any) -> list[Any]:
    """Put the refusal on ``client``'s page (with Sign out, to sign in as someone else); its handles."""
    gui = client.gui
    handles = [gui.add_html(refusal_html(viewer), order=-200),
               gui.add_markdown(f"signed in as {html.escape(account.name)}", order=-199)]
    if sign_out is not None:
        out = gui.add_button("Sign out", color="gray", order=-198)
        out.on_click(lambda _: pool.submit(sign_out))
        handles.append(out)
    return handles


class IdleClock:
    """Says when ``limit`` seconds have passed with nobody watching: since the clock started, or
    since the last time :meth:`expired` was told of a watcher."""

    def __init__(self, limit: float, now: float | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        if not limit > 0:
            raise ValueError(f"an idle limit must be positive, got {limit!r}")
        self.limit, self.clock = float(limit), clock
        self.last_watched = clock() if now is None else now

    def expired(self, watching: int, now: float | None = None) -> bool:
        """True once nobody (``watching`` == 0) has watched for the limit."""
        now = self.clock() if now is None else now
        if watching > 0:
            self.last_watched = now
            return False
        return now - self.last_watched >= self.limit
