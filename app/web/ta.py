"""The teaching assistant's panel: the lease and its queue, end, extend, hand over, clear a
quarantined rig, the audit trail.

Shown only to TA and admin accounts (whose KILL in the status bar works whoever flies); every
button is a request to the lease authority, which checks the role again from the session token
(a student's forged click is refused there).
"""

from __future__ import annotations

import datetime as _dt
import html
import logging
from typing import Any

import viser

from app.web.notes import LeaseNote
from app.web.roles import ClientLink

log = logging.getLogger(__name__)

EXTEND_S = 5 * 60.0
AUDIT_SHOWN = 12


def audit_table(entries: list[dict[str, Any]], limit: int = AUDIT_SHOWN) -> str:
    """The newest ``limit`` audit entries as an HTML table (time, user, action, detail), escaped."""
    rows = []
    for e in list(entries)[:limit]:
        try:
            when = _dt.datetime.fromtimestamp(float(e.get("t", 0))).strftime("%H:%M:%S")
        except (TypeError, ValueError, OverflowError, OSError):
            when = "?"
        detail = ", ".join(f"{k}={v}" for k, v in dict(e.get("detail") or {}).items())[:120]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in
                                      (when, str(e.get("user", ""))[:40], str(e.get("action", ""))[:40], detail))
                    + "</tr>")
    if not rows:
        return "<div>no entries</div>"
    return ('<table class="helilab-audit" style="font:11px sans-serif;border-collapse:collapse">'
            "<tr><th>time</th><th>user</th><th>action</th><th>detail</th></tr>" + "".join(rows) + "</table>")


def lease_check_html(lease: dict[str, Any]) -> str:
    """A rig being checked or quarantined, with the reason, as a TA reads it ("" otherwise)."""
    state = lease.get("state")
    if state not in ("checking", "quarantined"):
        return ""
    reason = html.escape(str(lease.get("reason") or "")[:200])
    then = "press Clear once it is safe" if state == "quarantined" else "the rig is offered once it passes"
    return (f'<br><span class="helilab-lease-check" data-state="{state}" style="color:#c92a2a">'
            f"{state}: {reason} ({then})</span>")


class TAPanel:
    """One TA's folder of lease controls on this browser."""

    def __init__(self, client: viser.ClientHandle, link: ClientLink, pool: Any) -> None:
        self.client, self.link, self.pool = client, link, pool
        gui = client.gui
        self.folder = gui.add_folder("Teaching assistant", order=-50)
        with self.folder:
            self.lease = gui.add_html("")
            row = gui.add_button_group("Lease", options=("End", "Extend 5 min", "Hand to next", "Take the rig",
                                                         "Clear"))
            row.on_click(lambda ev: self.pool.submit(self.lease_action, ev.target.value))
            self.target = gui.add_text("Hand to user", initial_value="", hint="a user's name")
            hand = gui.add_button("Hand to this user")
            hand.on_click(lambda _: self.pool.submit(self.hand_to, self.target.value))
            self.message = gui.add_markdown("")
            self.notes = LeaseNote()            # what the last action did, while its lease lasts
            refresh = gui.add_button("Refresh audit trail")
            refresh.on_click(lambda _: self.pool.submit(self.load_audit))
            self.audit = gui.add_html("")

    def show_lease(self, lease: dict[str, Any], text: str) -> str:
        """The panel's lease (HTML): the console's words, and a checked or quarantined rig's state
        and reason, which only the TA can clear."""
        return text + lease_check_html(lease)

    def note(self, lease: dict[str, Any]) -> str:
        """What the last action said, "" once the lease it spoke of has moved on (the page's thread)."""
        return self.notes.text(lease)

    def _say(self, reply: dict[str, Any], done: str) -> None:
        err = reply.get("error") or {}
        self.notes.say(done if reply.get("ok") else f"refused: {str(err.get('message', ''))[:200]}",
                       reply.get("lease") or self.link.lease)

    def lease_action(self, which: str) -> None:
        """End, extend, hand to the next in the queue, or take the rig (pool thread)."""
        if not self._staff():
            return
        if which == "End":
            self._say(self.link.ask("end"), "lease ended: the rig lands")
        elif which == "Extend 5 min":
            self._say(self.link.ask("extend", seconds=EXTEND_S), "lease extended by 5 min")
        elif which == "Hand to next":
            queue = list(self.link.lease.get("queue", []))
            if not queue:
                self.notes.say("nobody is queued", self.link.lease)
                return
            self.hand_to(str(queue[0]))
        elif which == "Take the rig":
            self.hand_to(self.link.account.name)
        elif which == "Clear":
            self._say(self.link.ask("clear"), "the rig is cleared: it is offered again")

    def hand_to(self, name: str) -> None:
        if not self._staff():
            return
        name = name.strip()[:100]
        if not name:
            self.notes.say("name a user to hand the rig to", self.link.lease)
            return
        reply = self.link.ask("hand_to", user=name)
        lease = reply.get("lease") or {}
        now = lease.get("state") == "leased" and lease.get("operator") == name
        self._say(reply, f"the rig is {name}'s now" if now else
                  f"the rig goes to {name} once it has landed and passed its check")
        self.load_audit()

    def load_audit(self) -> None:
        if not self._staff():
            return
        reply = self.link.ask("audit")
        if reply.get("ok"):
            self.audit.content = audit_table(list(reply.get("entries") or []))

    def _staff(self) -> bool:
        ok = self.link.account is not None and self.link.account.staff
        if not ok:
            log.warning("a TA action from a page without a TA account was refused")
        return ok

    def remove(self) -> None:
        self.folder.remove()
