"""A lease authority in this process, for tests: the service on the peer of an in-process pair of
Zenoh sessions, clocks the tests move, and what a client hears of it (:class:`Authority`).
:func:`running` starts one for a rig of its own; each test module's fixture names its users and
the service's options."""

from __future__ import annotations

import contextlib
import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from backend.access.db import LabDB
from backend.access.leases import LeasePolicy
from backend.access.service import AccessService, access_keys
from backend.bus.keys import RigKeys
from backend.bus.messages import to_json
from tests.access.conftest import FakeClock
from tests.labproc import ask, wait_for

SECRET = b"a lab secret of thirty-two bytes"
POLICY = LeasePolicy()               # the lab's own: 20 min slots, 3 min idle, 10 s grace, 60 s claim
RIGS = itertools.count(1)
AT_REST = {"armed": False, "manoeuvre": "", "faults": ["deadman"], "at_rest": True}     # a rig fit to hand over
FLYING = {"armed": True, "manoeuvre": "", "faults": [], "at_rest": False}


@dataclass
class Authority:
    """A lease authority of its own rig (no test hears another's), and what the client hears of it."""

    svc: AccessService
    db: LabDB
    client: zenoh.Session
    clock: FakeClock
    wall: FakeClock
    rig: str
    heard: dict[str, list[dict]] = field(default_factory=lambda: {"lease": [], "manoeuvre": [], "event": []})
    rig_says: dict = field(default_factory=lambda: dict(AT_REST))      # the rig's status, repeated as it would

    def says(self, status: dict) -> None:
        """The rig's status from now on, put on the bus (as the loop puts it) and heard."""
        self.rig_says = dict(status)
        self.client.put(self.keys.status, to_json(status))
        wait_for(lambda: self.svc.status.get(self.rig, (0, {}))[1] == status, 5, "the rig's status heard")

    @property
    def keys(self) -> RigKeys:
        return RigKeys(self.rig)

    @property
    def ak(self) -> dict[str, str]:
        return access_keys(self.rig)

    def later(self, seconds: float) -> None:
        """Both clocks move on ``seconds``, and the service ticks."""
        self.clock.advance(seconds)
        self.wall.advance(seconds)
        self.svc.rig_status(self.rig, dict(self.rig_says))     # the loop's 10 Hz status, on the fake clock
        self.svc.tick()

    def signin(self, name: str, client: str = "t") -> dict:
        return ask(self.client, self.ak["signin"], {"name": name, "password": f"{name}'s password", "client": client})

    def request(self, token: str, do: str, **extra) -> dict:
        return ask(self.client, self.ak["request"], {"token": token, "do": do, **extra})

    def view(self) -> dict:
        """The lease as the authority holds it now."""
        return self.svc.books[self.rig].view(self.clock())

    def lease(self) -> dict:
        """The lease as last published: the one a console shows."""
        return self.heard["lease"][-1]

    def published(self, cond, what: str) -> None:
        """Wait until the lease published on the bus is as ``cond`` says."""
        wait_for(lambda: self.heard["lease"] and cond(self.lease()), 5, what)

    def ended(self, why: str, what: str) -> None:
        """Wait until the published lease has ended, ``why`` said."""
        self.published(lambda v: v["state"] != "leased" and v["ended_why"] == why, what)
        assert self.lease()["ended_why"] == why



@contextlib.contextmanager
def running(bus_pair: tuple[zenoh.Session, zenoh.Session], db_path: Path, prefix: str,
            users: tuple[tuple[str, str, str], ...], hears: tuple[str, ...] = ("lease", "manoeuvre", "event"),
            wait_free: bool = True, **options: Any) -> Iterator[Authority]:
    """A lease authority of its own rig (``prefix`` and a number) with ``users`` ((name, role,
    group), each with the password "<name>'s password"), the client subscribed to what it
    ``hears``; ``options`` go to :class:`AccessService` (a lease secret, cameras; an option
    given as a function is called with the rig's name)."""
    peer, client = bus_pair
    rig = f"{prefix}{next(RIGS)}"
    clock, wall = FakeClock(5000.0), FakeClock(1_800_000_000.0)
    db = LabDB(db_path, clock=wall)
    for name, role, group in users:
        db.add_user(name, role, group, "", f"{name}'s password")
    a = Authority(None, db, client, clock, wall, rig)          # type: ignore[arg-type]  (the service next)
    keys_of = {"lease": a.ak["lease"], "manoeuvre": a.keys.manoeuvre, "event": a.ak["event"]}
    subs = [client.declare_subscriber(keys_of[into], lambda s, into=into: a.heard[into].append(
        json.loads(s.payload.to_bytes()))) for into in hears]
    options = {k: v(rig) if callable(v) else v for k, v in options.items()}
    a.svc = AccessService(peer, db, [rig], SECRET, POLICY, clock=clock, wall=wall, **options)
    a.svc.rig_status(rig, dict(AT_REST))
    a.svc.tick()
    try:
        if wait_free:
            a.published(lambda v: v["state"] == "free", "the lease authority's first lease")
        yield a
    finally:
        a.svc.close()
        for sub in subs:
            sub.undeclare()
        db.close()
