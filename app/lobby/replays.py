"""The lobby's side of the lab's replay service (``helilab replays``): it asks, the service starts.

A page's Replay asks ``helilab/lab/replay/start`` for the signed-in user (their name and session
token, which the service has the lease authority vouch for) and follows its replies: the slot
claimed and the recording being fetched, the replay starting, its console's address once it
serves. The lobby's loop asks ``replay/list`` once a second (without waiting for the answer), so
that a page learns its replay has ended and whether the lab has replay slots at all (no slot, no
Replay button). The wire is :mod:`backend.replays.service`'s; the lobby starts no process.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import zenoh

from backend.bus.keys import lab_key
from backend.bus.messages import to_json
from backend.bus.replies import LabError, NoAnswer, ask, decode_reply, error_reply

log = logging.getLogger(__name__)

MAX_REPLY_BYTES = 65536
MAX_SLOTS = 16
START_TIMEOUT_S = 240.0      # the authority, the fetch (at most 120 s) and the console's start (at most 90 s)
ASK_TIMEOUT_S = 10.0
WHO = "the replay service"
LIST_EVERY_S = 1.0
STARTS = 8                   # starts followed at once (each waits on the service for a minute or more)


@dataclass(frozen=True)
class Row:
    """One slot of the service's list: its number, address, holder ("" free) and claim."""

    slot: int
    url: str
    owner: str
    claim: int


def rows_of(reply: dict[str, Any]) -> list[Row] | None:
    """The slots of a list reply, every field of its type; None for a reply that is not one."""
    slots = reply.get("slots")
    if not reply.get("ok") or not isinstance(slots, list) or len(slots) > MAX_SLOTS:
        return None
    out = []
    for r in slots:
        if not isinstance(r, dict):
            return None
        slot, url, owner, claim = r.get("slot"), r.get("url"), r.get("owner"), r.get("claim")
        if not (isinstance(slot, int) and isinstance(claim, int) and isinstance(url, str) and isinstance(owner, str)) \
                or isinstance(slot, bool) or isinstance(claim, bool):
            return None
        out.append(Row(slot, url[:500], owner[:100], claim))
    return out


class ReplayDesk:
    """The lobby's requests to the replay service (see the module text), on ``session``."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._lock = threading.Lock()
        self._rows: dict[int, Row] = {}
        self._asked = self._heard = 0.0          # when the newest list was asked; when the one heard was
        self.idle_s = 0.0
        self._threads = ThreadPoolExecutor(max_workers=STARTS, thread_name_prefix="helilab-lobby-replay")

    # --- the list -----------------------------------------------------------------------
    def poll(self, now: float | None = None) -> None:
        """Ask for the list once every :data:`LIST_EVERY_S` (the lobby's loop); the answer comes on a Zenoh thread."""
        now = time.monotonic() if now is None else now
        if now - self._asked < LIST_EVERY_S:
            return
        self._asked = asked = now
        try:
            self.session.get(lab_key("replay_list"), lambda r: self._on_list(r, asked), payload=to_json({}),
                             timeout=ASK_TIMEOUT_S)
        except zenoh.ZError as exc:
            log.warning("replay list: %s", exc)

    def _on_list(self, reply: Any, asked: float) -> None:
        try:
            obj = decode_reply(reply, WHO, MAX_REPLY_BYTES)
        except LabError:
            return
        rows, idle = rows_of(obj), obj.get("idle_s")
        if rows is None:
            return
        with self._lock:
            if asked >= self._heard:
                self._rows, self._heard = {r.slot: r for r in rows}, asked
                if isinstance(idle, (int, float)) and not isinstance(idle, bool):
                    self.idle_s = float(idle)

    @property
    def slots(self) -> int:
        """How many slots the service said it has (0: none, or it has not answered yet)."""
        with self._lock:
            return len(self._rows)

    def ended(self, slot: int, claim: int, since: float) -> bool:
        """Whether the replay of that claim has ended, by a list asked after ``since`` (monotonic s)."""
        with self._lock:
            if self._heard <= since:
                return False
            row = self._rows.get(slot)
        return row is None or row.claim != claim or not row.owner

    # --- start and stop -----------------------------------------------------------------
    def submit(self, fn: Callable[..., None], *args: Any) -> None:
        """Run ``fn(*args)``, a page's replay start, on the desk's own threads (never the lobby's pool,
        which serves Kill all and the lease actions); what it raises is logged."""
        def run() -> None:
            try:
                fn(*args)
            except Exception:                    # noqa: BLE001: said in the log
                log.exception("a replay start failed")

        self._threads.submit(run)

    def start(self, user: str, token: str, rig: str, file: str, progress: Callable[[dict[str, Any]], None],
              closed: Callable[[], bool]) -> dict[str, Any]:
        """Ask the service to replay ``file`` of ``rig`` for ``user``; ``progress`` gets each reply before
        the last, which is returned (a refusal as the bus's one error reply, :func:`error_reply`). A page
        that closed (``closed()``) before its replay was ready stops it."""
        last = error_reply(NoAnswer(f"{WHO} did not answer"))
        body = {"user": user, "token": token, "rig": rig, "file": file}
        try:
            for reply in self.session.get(lab_key("replay_start"), payload=to_json(body), timeout=START_TIMEOUT_S,
                                          consolidation=zenoh.ConsolidationMode.NONE):    # every reply, in turn
                last = decode_reply(reply, WHO, MAX_REPLY_BYTES)
                if not last.get("ok") or last.get("state") == "ready":
                    break
                progress(last)
                if closed():
                    break
        except LabError as exc:                  # the service's refusal, or a reply that breaks the wire
            last = error_reply(exc)
        except zenoh.ZError as exc:
            log.warning("replay start: %s", exc)
        if closed() and last.get("ok"):
            self.stop(user, token, last.get("slot"), last.get("claim"))
        return last

    def stop(self, user: str, token: str, slot: Any, claim: Any) -> None:
        """Stop that claim's replay (a page that left while it started)."""
        body = {"user": user, "token": token, "slot": slot, "claim": claim}
        try:
            log.info("replay stop of %s: %s", user, ask(self.session, lab_key("replay_stop"), body, ASK_TIMEOUT_S, WHO,
                                                        MAX_REPLY_BYTES))
        except LabError as exc:
            log.warning("replay stop of %s: %s (%s)", user, exc.message, exc.code)

    def close(self) -> None:
        self._threads.shutdown(wait=False, cancel_futures=True)
