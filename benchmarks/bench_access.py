"""The cost of the lab's access control, over real processes and Zenoh on loopback; prints a table.

Run: ``python benchmarks/bench_access.py [--quick]``. Measures

- the router's sign-in and access control on the joystick -> changed volts round trip and on one
  bus hop, as a ratio to an open router: both labs (router, backend, client) run at once and the
  round trips alternate between them, so both see the same machine;
- a lease hand-over over the bus (``helilab backend --leases``, ``helilab access``): the operator
  leaves -> the rig has landed and the next operator holds the lease -> that operator's Arm is
  accepted (armed in telemetry), from the table and from hover;
- the lease authority's replies: sign-in (argon2id at its production cost), resume, a lease request.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.access.acl import LabAccess  # noqa: E402
from backend.access.rights import lease_key  # noqa: E402
from backend.access.db import LabDB  # noqa: E402
from backend.access.service import access_keys  # noqa: E402
from backend.bus import keys  # noqa: E402
from backend.bus.messages import to_json  # noqa: E402
from backend.bus.session import open_session  # noqa: E402
from backend.bus.telemetry import unpack_telemetry  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import helilab, router, stop, wait_for  # noqa: E402

K = keys.RigKeys("default")
AK = access_keys("default")
PING = K.record_cmd          # a key the console may both put and receive, which nothing else listens to


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


class Side:
    """One lab: a router (open, or with the lab's access file), a backend, a client session."""

    def __init__(self, access: LabAccess | None) -> None:
        args = ("--lab-config", str(access.path)) if access else ()
        self.router, self.ep = router(*args)
        self.backend = helilab("backend", "--connect", self.ep, *args)
        auth = access.credentials("console") if access else None
        self._cm = open_session("client", connect=[self.ep], auth=auth)
        self.s = self._cm.__enter__()
        self._cm2 = open_session("client", connect=[self.ep], auth=auth)    # a second client: hops via the router
        self.s2 = self._cm2.__enter__()
        self.last: list = [None]
        self.seen = threading.Event()
        self.want: dict = {}
        self.pong = threading.Event()
        self.subs = [self.s.declare_subscriber(K.telemetry, self._on_tel),
                     self.s2.declare_subscriber(PING, lambda _s: self.pong.set())]
        wait_for(lambda: self.last[0] is not None, 60, "telemetry")
        self.s.put(K.arm, b"{}")
        end = time.monotonic() + 1.5
        while time.monotonic() < end:            # off the table, so the stick moves the volts at once
            self.s.put(K.reference, to_json({"edot_c": 0.3}))
            time.sleep(0.02)

    def _on_tel(self, sample) -> None:
        tm = unpack_telemetry(sample.payload.to_bytes())
        self.last[0] = tm
        w = self.want
        if w and tm.r[0] * w["x"] > 0 and tm.u != w["before"]:
            w["t"] = time.monotonic()
            self.seen.set()

    def joystick(self, x: float) -> float | None:
        """Joystick put -> telemetry with the changed volts [ms]."""
        self.seen.clear()
        self.want.update(x=x, before=self.last[0].u)
        t0 = time.monotonic()
        self.s.put(K.joystick, to_json({"x": x, "y": -0.3, "held": True}))
        got = (self.want["t"] - t0) * 1e3 if self.seen.wait(0.2) else None
        self.want.clear()
        return got

    def hop(self) -> float | None:
        """One client to the router to the other client [ms]."""
        self.pong.clear()
        t0 = time.monotonic()
        self.s.put(PING, b"{}")
        return (time.monotonic() - t0) * 1e3 if self.pong.wait(0.2) else None

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self._cm.__exit__(None, None, None)
        self._cm2.__exit__(None, None, None)
        stop(self.backend)
        stop(self.router)


def acl_overhead(n: int, folder: Path):
    access = LabAccess.create(folder / "access.json", ["default"])
    sides = {"open": Side(None), "acl": Side(access)}
    try:
        joy: dict[str, list[float]] = {k: [] for k in sides}
        hop: dict[str, list[float]] = {k: [] for k in sides}
        for i in range(n):
            for name, side in (sides.items() if i % 2 == 0 else reversed(sides.items())):
                v = side.joystick(0.5 if i % 2 == 0 else -0.5)
                if v is not None:
                    joy[name].append(v)
                h = side.hop()
                if h is not None:
                    hop[name].append(h)
                time.sleep(0.02)
    finally:
        for side in sides.values():
            side.close()
    for what, xs in (("joystick -> volts round trip", joy), ("client -> router -> client", hop)):
        o, a = xs["open"], xs["acl"]
        yield (f"{what}, open router", f"p50 {pct(o, 50):.2f} ms, p99 {pct(o, 99):.2f} ms (n = {len(o)})", "")
        yield (f"{what}, sign-in + access control", f"p50 {pct(a, 50):.2f} ms, p99 {pct(a, 99):.2f} ms "
               f"(n = {len(a)}); {pct(a, 50) / pct(o, 50):.2f}x p50, {pct(a, 99) / pct(o, 99):.2f}x p99", "")


def ask(session, key: str, body: dict, timeout: float = 10.0) -> dict:
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=timeout):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


class LeasedLab:
    """Router with access control, ``backend --leases``, ``helilab access``, a console and an observer."""

    def __init__(self, folder: Path, users: list[str]) -> None:
        self.access = LabAccess.create(folder / "access.json", ["default"])
        db = LabDB(folder / "lab.db")
        for u in users:
            db.add_user(u, "student", "g1", "", f"{u}'s password")      # argon2id at its production cost
        db.close()
        lab = ("--lab-config", str(self.access.path))
        self.router, ep = router(*lab)
        self.backend = helilab("backend", "--connect", ep, "--leases", *lab)
        self.service = helilab("access", "--rig", "default", "--connect", ep, "--lab-db", str(folder / "lab.db"), *lab)
        self._cm = open_session("client", connect=[ep], auth=self.access.credentials("console"))
        self.s = self._cm.__enter__()
        self.tel: list = [None]
        self.lease: list[dict] = [{}]
        self.subs = [self.s.declare_subscriber(K.telemetry, lambda x: self.tel.__setitem__(0, unpack_telemetry(x.payload.to_bytes()))),
                     self.s.declare_subscriber(AK["lease"], lambda x: self.lease.__setitem__(0, json.loads(x.payload.to_bytes())))]
        wait_for(lambda: self.tel[0] is not None and self.lease[0], 60, "telemetry and the lease authority")

    def signed(self, epoch: int) -> dict:
        """The epoch and its key, as the operator's console has them from the lease authority."""
        return {"epoch": epoch, "lease": lease_key(self.access.lease_secret, "default", epoch)}

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self._cm.__exit__(None, None, None)
        for p in (self.service, self.backend, self.router):
            stop(p)


def handover(runs: int, from_hover: bool, folder: Path):
    lab = LeasedLab(folder, ["ann", "bob"])
    try:
        tok = {u: ask(lab.s, AK["signin"], {"name": u, "password": f"{u}'s password"})["token"] for u in ("ann", "bob")}
        landed, armed = [], []
        holder, other = "ann", "bob"

        def here(user: str) -> None:      # a console open, as consoles report it: each grant is claimed
            ask(lab.s, AK["request"], {"token": tok[user], "do": "browsers", "count": 1})

        here(holder)
        ask(lab.s, AK["request"], {"token": tok[holder], "do": "join"})
        for _ in range(runs):
            wait_for(lambda: lab.lease[0].get("operator") == holder and lab.lease[0]["state"] == "leased", 30, "a lease")
            epoch = lab.lease[0]["epoch"]
            lab.s.put(K.arm, to_json(lab.signed(epoch)))
            wait_for(lambda: lab.tel[0].armed, 10, "armed")
            if from_hover:
                lab.s.put(K.manoeuvre, to_json({"name": "takeoff", **lab.signed(epoch)}))
                wait_for(lambda: abs(lab.tel[0].xhat[2]) < 0.05, 60, "hover")
                time.sleep(1.5)
            here(other)
            ask(lab.s, AK["request"], {"token": tok[other], "do": "join"})
            t0 = time.monotonic()
            ask(lab.s, AK["request"], {"token": tok[holder], "do": "leave"})
            wait_for(lambda: lab.lease[0].get("operator") == other and lab.lease[0]["state"] == "leased", 90,
                     "the next operator's lease")
            t1 = time.monotonic()
            new = lab.lease[0]["epoch"]
            while not lab.tel[0].armed and time.monotonic() - t1 < 10:
                lab.s.put(K.arm, to_json(lab.signed(new)))          # as the next console would, on its lease
                time.sleep(0.005)
            t2 = time.monotonic()
            landed.append(t1 - t0)
            armed.append((t2 - t1) * 1e3)
            lab.s.put(K.kill, b"{}")
            holder, other = other, holder
    finally:
        lab.close()
    where = "from hover" if from_hover else "from the table (armed)"
    yield (f"hand-over {where}: leave -> landed, next lease",
           f"median {np.median(landed):.2f} s, max {max(landed):.2f} s (n = {len(landed)})", "reported")
    yield (f"hand-over {where}: next lease -> its Arm armed",
           f"median {np.median(armed):.0f} ms, max {max(armed):.0f} ms", "")


def replies(n: int, folder: Path):
    lab = LeasedLab(folder, ["ann"])
    try:
        signin, resume, request = [], [], []
        for i in range(n):
            t0 = time.monotonic()
            got = ask(lab.s, AK["signin"], {"name": "ann", "password": "ann's password", "client": f"bench{i}"})
            signin.append((time.monotonic() - t0) * 1e3)
            t0 = time.monotonic()
            ask(lab.s, AK["signin"], {"resume": got["token"]})
            resume.append((time.monotonic() - t0) * 1e3)
            t0 = time.monotonic()
            ask(lab.s, AK["request"], {"token": got["token"], "do": "browsers", "count": 1})
            request.append((time.monotonic() - t0) * 1e3)
    finally:
        lab.close()
    for what, xs in (("sign-in (argon2id, production cost)", signin),
                     ("resume from a session token (a reload)", resume), ("a lease request", request)):
        yield (f"lease authority's reply, {what}", f"p50 {pct(xs, 50):.1f} ms, p99 {pct(xs, 99):.1f} ms (n = {n})", "")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    table = Table("Access control and leases (real processes over Zenoh on loopback)")
    with tempfile.TemporaryDirectory() as d:
        for i, (name, fn) in enumerate([
                ("ACL overhead", lambda f: acl_overhead(100 if args.quick else 300, f)),
                ("lease hand-over from the table", lambda f: handover(2 if args.quick else 5, False, f)),
                ("lease hand-over from hover", lambda f: handover(1 if args.quick else 2, True, f)),
                ("lease authority replies", lambda f: replies(10 if args.quick else 30, f))]):
            folder = Path(d) / str(i)
            folder.mkdir()
            table.measure(name, lambda fn=fn, folder=folder: fn(folder))
    sys.exit(1 if table.failed else 0)


if __name__ == "__main__":
    main()
