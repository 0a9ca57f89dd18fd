"""What tests/access shares: cheap password hashing, a clock the tests move, and an in-process bus."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh
from argon2 import PasswordHasher

from tests.labproc import pair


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


@pytest.fixture(scope="module")
def bus_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(peer, client): two Zenoh sessions in this process, no router. The peer listens on a loopback
    port the system picks (``:0``), bound from the start and for the module, so no other process can
    take it in between; the client connects to it, as a console connects to the lab."""
    with pair() as (peer, client, _):
        yield peer, client
