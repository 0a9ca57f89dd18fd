"""What tests/access shares: cheap password hashing, a clock the tests move, and an in-process bus."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
import zenoh
from argon2 import PasswordHasher

from backend.bus.session import open_session


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch):
    """argon2 at its production cost takes about a second a hash on a busy test machine: tests hash
    cheaply, and one test checks that production uses the recommended cost."""
    monkeypatch.setattr("backend.access.passwords._HASHER", PasswordHasher(time_cost=1, memory_cost=1024,
                                                                           parallelism=1))


class FakeClock:
    """A clock [s] that moves only when a test says so (``clock.t += 30``, or :meth:`advance`)."""

    def __init__(self, t: float) -> None:
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, seconds: float) -> float:
        self.t += seconds
        return self.t


def listening_endpoint(session: zenoh.Session) -> str:
    """The TCP endpoint ``session`` (a peer with its admin space on) listens on, from its admin space."""
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/peer", timeout=5.0):
        if reply.ok is not None:
            return next(loc for loc in json.loads(reply.ok.payload.to_bytes())["locators"] if loc.startswith("tcp/"))
    raise RuntimeError("the peer did not say where it listens")


@pytest.fixture(scope="module")
def bus_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(peer, client): two Zenoh sessions in this process, no router. The peer listens on a loopback
    port the system picks (``:0``), bound from the start and for the module, so no other process can
    take it in between; the client connects to it, as a console connects to the lab."""
    with open_session("peer", listen=["tcp/127.0.0.1:0"], settings={"adminspace/enabled": True}) as peer:
        with open_session("client", connect=[listening_endpoint(peer)]) as client:
            yield peer, client
