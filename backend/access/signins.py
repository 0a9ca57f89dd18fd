"""Sign-ins with a password, hashed off the lease authority's request path.

A password's hash (argon2id) takes a fifth of a second to seconds on a loaded machine. The lease
authority hands each such sign-in to :class:`SigninQueue`: one worker thread answers them in order,
from a queue of at most :data:`QUEUE` waiting; a full queue (or a sign-in waiting longer than
:data:`WAIT_S`, whose asker has given up) is answered ``throttled`` at once. Presence, input and
every other request never wait behind a hash (the database holds no lock while hashing either).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any, Callable

import zenoh

from backend.access.db import Throttled
from backend.bus.messages import MAX_QUERY_BYTES, MessageError, parse_bounded, to_json
from backend.bus.replies import error_reply, respond

log = logging.getLogger(__name__)
QUEUE = 8          # password sign-ins waiting for the worker, at most
WAIT_S = 10.0      # one waiting longer is answered throttled (the console asks with a 15 s timeout)
NO_HASH = ("resume", "signout", "invite")


def needs_hash(payload: bytes, max_depth: int = 4) -> bool:
    """Whether a sign-in payload is one with a password (the others need no hash)."""
    try:
        body = parse_bounded(payload, "access", MAX_QUERY_BYTES, max_depth, finite=True)
    except MessageError:
        return False            # refused inline, at once
    return isinstance(body, dict) and not any(k in body for k in NO_HASH)


class SigninQueue:
    """The worker that answers password sign-ins (``handler``: the service's sign-in of one rig)."""

    def __init__(self, limits: dict[str, Any], clock: Callable[[], float] = time.monotonic) -> None:
        self.limits, self.clock = limits, clock
        self._q: queue.Queue[tuple[zenoh.Query, Callable, str, float] | None] = queue.Queue(QUEUE)
        self._thread = threading.Thread(target=self._run, name="helilab-access-signin", daemon=True)
        self._thread.start()

    def on_query(self, query: zenoh.Query, handler: Callable[[dict], dict], key: str) -> None:
        """A sign-in query (a Zenoh thread): answered here when it needs no hash, else queued."""
        payload = query.payload
        raw = payload.to_bytes() if payload is not None and len(payload) <= MAX_QUERY_BYTES else b""
        if not raw or not needs_hash(raw, self.limits.get("max_depth", 4)):
            try:
                respond(query, handler, "access", None, key, **self.limits)
            finally:
                query.drop()
            return
        try:
            self._q.put_nowait((query, handler, key, self.clock()))
        except queue.Full:
            self._throttle(query, "too many sign-ins at once: try again in a few seconds")

    @staticmethod
    def _throttle(query: zenoh.Query, why: str) -> None:
        try:
            query.reply_err(to_json(error_reply(Throttled(why))))
        except Exception:               # noqa: BLE001: the asker left
            log.debug("a throttled sign-in could not be answered")
        finally:
            query.drop()

    def _run(self) -> None:
        while (item := self._q.get()) is not None:
            query, handler, key, since = item
            if self.clock() - since > WAIT_S:
                self._throttle(query, "the sign-in waited too long: try again")
                continue
            try:
                respond(query, handler, "access", None, key, **self.limits)
            finally:
                query.drop()

    def close(self) -> None:
        try:
            self._q.put(None, timeout=1.0)
        except queue.Full:
            log.warning("the sign-in worker is busy at close")
        self._thread.join(2.0)
