"""Messages tied to a lease: said after an action, gone once the lease they speak of has moved on.

"The rig goes to bob once it has landed" is true while that lease lands; once bob has the rig it
is false, and a page that still shows it misleads. A :class:`LeaseNote` keeps one message with
the lease it was said under (the reply's view of the lease, or the page's at the time) and gives
it back only while the lease the page hears is still that one.

The page hears the lease from the bus, which may lag a reply: a note is dropped only once the
page has heard its lease and then another, or a later epoch than the note's (never because the
bus has not caught up yet).
"""

from __future__ import annotations

import threading
from typing import Any

Moment = tuple[Any, Any, Any]


def moment(lease: dict[str, Any] | None) -> Moment:
    """What a note speaks of: the lease's epoch, state and operator."""
    lease = lease or {}
    return lease.get("epoch"), lease.get("state"), lease.get("operator")


def _later(heard: Any, said: Any) -> bool:
    ints = all(isinstance(e, int) and not isinstance(e, bool) for e in (heard, said))
    return ints and heard > said


class LeaseNote:
    """One message of a page, written by the pool thread that did the action, read by the thread
    that draws the page (a lock between them)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._text = ""
        self._at: Moment | None = None      # the lease the text speaks of (None: not tied)
        self._heard = False                  # the page has heard that lease since

    def say(self, text: str, lease: dict[str, Any] | None = None) -> None:
        """Show ``text`` while the lease is ``lease`` (None: until something else is said)."""
        with self._lock:
            self._text, self._at, self._heard = text, (moment(lease) if lease else None), False

    def text(self, lease: dict[str, Any] | None) -> str:
        """The message to show beside the lease the page hears now ("" once it has moved on)."""
        now = moment(lease)
        with self._lock:
            if self._at is None:
                return self._text
            if now == self._at:
                self._heard = True
            elif self._heard or _later(now[0], self._at[0]):
                self._text, self._at, self._heard = "", None, False
            return self._text
