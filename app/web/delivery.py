"""Messages to the browsers that keep flowing: viser's message buffers are woken only on the
server's event loop, and a browser whose messages stopped flowing is noticed, woken, then closed.

Every change of a viser handle ends in its buffer's ``push``, which takes the buffer's own lock
for the buffer and then sets the buffer's ``asyncio.Event`` in the calling thread (besides through
``call_soon_threadsafe``). Set from a frame or pool thread while the loop waits on it, the event's
waiter list is iterated in one thread and changed in the other (``deque mutated during
iteration``), or its waiter is resolved without the loop being told: that browser's sender then
waits forever and its page gets nothing but pings. :func:`install` makes each buffer's event hand
a ``set`` from any other thread to the loop: the server's broadcast buffer at once, each page's
own buffer as its connection opens (on the loop, before its sender waits).

:class:`Delivery` is the watch on the result: a page whose buffer holds messages its sender has
not taken for :data:`WAKE_S` is woken (its event cleared and set on the loop), and one still
stuck after :data:`CLOSE_S` is disconnected, so that its page reconnects instead of showing a
frozen state.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from typing import Any

import viser

log = logging.getLogger(__name__)

WAKE_S = 3.0      # messages waiting this long untaken: the page's sender is woken
CLOSE_S = 10.0    # and this long: the page's connection is closed (the page reconnects)


class LoopEvent(asyncio.Event):
    """An :class:`asyncio.Event` whose :meth:`set` from another thread than its loop's runs on that
    loop (``call_soon_threadsafe``); on the loop it sets at once."""

    home: asyncio.AbstractEventLoop

    def set(self) -> None:
        if _running(self.home):
            super().set()
            return
        if self.is_set():
            # already set, not yet taken: the sender clears it, then reads the buffer's message
            # counter, which counts the message just pushed. A frame pushes a dozen messages per
            # page: one wake each would be a dozen ``call_soon_threadsafe`` (a pipe write each)
            return
        try:
            self.home.call_soon_threadsafe(self.set_here)
        except RuntimeError:          # the loop closed (the server stopped): nobody waits any more
            pass

    def set_here(self) -> None:
        """Set it (on the loop)."""
        asyncio.Event.set(self)


def _running(loop: asyncio.AbstractEventLoop) -> bool:
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False


def guard(event: asyncio.Event, loop: asyncio.AbstractEventLoop) -> LoopEvent:
    """Make ``event`` a :class:`LoopEvent` of ``loop`` in place (its state and waiters kept; safe
    from any thread: a ``set`` already running finishes as it began)."""
    event.home = loop                     # type: ignore[attr-defined]
    event.__class__ = LoopEvent
    return event                          # type: ignore[return-value]


def _infra(server: viser.ViserServer) -> Any:
    infra = getattr(server, "_websock_server", None)
    if infra is None or not hasattr(infra, "_broadcast_buffer") or not hasattr(infra, "_client_state_from_id"):
        raise RuntimeError("this viser keeps its message buffers elsewhere: the console cannot guard them")
    return infra


def install(server: viser.ViserServer) -> None:
    """Guard every message buffer of ``server``, those of pages yet to connect as they connect."""
    infra = _infra(server)
    loop = server.get_event_loop()
    guard(infra._broadcast_buffer.message_event, loop)

    def connected(conn: Any) -> None:     # viser's loop, before the page's sender starts
        guard(conn.get_message_buffer().message_event, loop)

    infra.on_client_connect(connected)
    for state in list(infra._client_state_from_id.values()):   # pages already there
        guard(state.message_buffer.message_event, loop)


@dataclass
class _Seen:
    taken: tuple[int, int]        # where the page's senders were (own buffer, broadcast)
    since: float                  # since when, with messages waiting
    woken: bool = False


class Delivery:
    """The watch on every page's messages (:meth:`check`, from the frame loop, about once a second)."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.infra = _infra(server)
        self.loop = server.get_event_loop()
        self._seen: dict[int, _Seen] = {}
        self.woken = self.closed = 0      # how often (the frame thread's only)

    def check(self, now: float) -> None:
        """Wake, then close, each page whose buffers held untaken messages since ``WAKE_S`` and
        ``CLOSE_S`` before ``now`` (monotonic seconds)."""
        states = dict(self.infra._client_state_from_id)
        for gone in set(self._seen) - set(states):
            del self._seen[gone]
        shared = self.infra._broadcast_buffer
        for cid, state in states.items():
            own = state.message_buffer
            taken = (own.generator_cursors.get(cid, -1), shared.generator_cursors.get(cid, -1))
            waiting = own.message_counter - 1 > taken[0] or shared.message_counter - 1 > taken[1]
            seen = self._seen.get(cid)
            if not waiting or seen is None or seen.taken != taken:
                self._seen[cid] = _Seen(taken, now)
                continue
            if now - seen.since >= CLOSE_S:
                log.warning("messages to browser %d have not left for %.0f s: its connection is closed "
                            "(the page reconnects)", cid, now - seen.since)
                self._close(cid)
                self._seen[cid] = _Seen(taken, now)
            elif now - seen.since >= WAKE_S and not seen.woken:
                log.warning("messages to browser %d have not left for %.0f s: its sender is woken",
                            cid, now - seen.since)
                seen.woken = True
                self.woken += 1
                self.loop.call_soon_threadsafe(_wake, own, shared)

    def _close(self, cid: int) -> None:
        conn = self.infra._live_connections.get(cid)
        if conn is None:
            return
        self.closed += 1
        asyncio.run_coroutine_threadsafe(conn.close(1011, "messages stopped flowing"), self.loop)


def _wake(*buffers: Any) -> None:
    """On the loop: each buffer's event cleared and set again, which resolves a waiter a set from
    another thread left pending (a spurious wake of a healthy sender costs one empty window)."""
    for buffer in buffers:
        event = buffer.message_event
        event.clear()
        asyncio.Event.set(event)
