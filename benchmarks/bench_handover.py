"""The lease hand-over that fails closed, timed over real processes: leave -> the rig landed,
checked at rest and granted to the next operator, from the table (armed) and from hover, idle
and beside two CPU-busy processes; and the next operator's first Arm. Prints a table (p50, p95)
with the load average each part started at.

    python benchmarks/bench_handover.py [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.bus.messages import to_json  # noqa: E402
from benchmarks.bench_access import AK, K, LeasedLab, ask  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.conftest import cpu_busy  # noqa: E402
from tests.labproc import wait_for  # noqa: E402


def _leased(lab: LeasedLab, user: str) -> bool:
    return lab.lease[0].get("operator") == user and lab.lease[0].get("state") == "leased"


def _fly(lab: LeasedLab, epoch: int, from_hover: bool) -> None:
    lab.s.put(K.arm, to_json(lab.signed(epoch)))
    wait_for(lambda: lab.tel[0].armed, 10, "armed")
    if from_hover:
        lab.s.put(K.manoeuvre, to_json({"name": "takeoff", **lab.signed(epoch)}))
        wait_for(lambda: abs(lab.tel[0].xhat[2]) < 0.05, 90, "hover")
        time.sleep(1.5)


def runs(lab: LeasedLab, n: int, from_hover: bool) -> tuple[list[float], list[float]]:
    """``n`` hand-overs between ann and bob: (leave -> next lease [s], next lease -> armed [ms])."""
    tok = {u: ask(lab.s, AK["signin"], {"name": u, "password": f"{u}'s password"})["token"] for u in ("ann", "bob")}
    granted, armed = [], []
    holder, other = "ann", "bob"
    ask(lab.s, AK["request"], {"token": tok[holder], "do": "join", "present": True})
    for _ in range(n):
        wait_for(lambda: _leased(lab, holder), 60, "a lease")
        _fly(lab, lab.lease[0]["epoch"], from_hover)
        ask(lab.s, AK["request"], {"token": tok[other], "do": "join", "present": True})
        t0 = time.monotonic()
        ask(lab.s, AK["request"], {"token": tok[holder], "do": "leave"})
        wait_for(lambda: _leased(lab, other), 120, "the next operator's lease")
        t1 = time.monotonic()
        lab.s.put(K.arm, to_json(lab.signed(lab.lease[0]["epoch"])))    # the next console's first Arm, once
        with contextlib.suppress(TimeoutError):
            wait_for(lambda: lab.tel[0].armed, 5, "the first Arm")
        granted.append(t1 - t0)
        armed.append((time.monotonic() - t1) * 1e3 if lab.tel[0].armed else float("inf"))
        lab.s.put(K.kill, b"{}")
        wait_for(lambda: not lab.tel[0].armed, 10, "killed")
        holder, other = other, holder
    ask(lab.s, AK["request"], {"token": tok[holder], "do": "leave"})
    return granted, armed


def part(n: int, from_hover: bool, loaded: bool, folder: Path):
    load = os.getloadavg()[0]
    with cpu_busy() if loaded else contextlib.nullcontext():
        lab = LeasedLab(folder, ["ann", "bob"])
        try:
            granted, armed = runs(lab, n, from_hover)
        finally:
            lab.close()
    where = "hover" if from_hover else "table (armed)"
    beside = "2 CPU hogs" if loaded else "idle"
    p = lambda xs, q: float(np.percentile(xs, q))      # noqa: E731
    yield (f"hand-over, {where}, {beside}: leave -> checked, next lease",
           f"p50 {p(granted, 50):.2f} s, p95 {p(granted, 95):.2f} s (n = {n}, load {load:.1f})", "reported")
    first = sum(np.isfinite(armed))
    yield (f"hand-over, {where}, {beside}: next lease -> first Arm armed",
           f"p50 {p(armed, 50):.0f} ms, p95 {p(armed, 95):.0f} ms ({first}/{n} armed, polled 0.1 s)", f"{n}/{n}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    table = Table("Lease hand-over, checked before each grant (real processes over Zenoh on loopback)")
    with tempfile.TemporaryDirectory() as d:
        for i, (hover, loaded) in enumerate([(False, False), (True, False), (False, True), (True, True)]):
            n = (1 if hover else 2) if args.quick else (3 if hover else 6)
            folder = Path(d) / str(i)
            folder.mkdir()
            table.measure(f"hand-over {'hover' if hover else 'table'} {'loaded' if loaded else 'idle'}",
                          lambda n=n, hover=hover, loaded=loaded, folder=folder: part(n, hover, loaded, folder))
    sys.exit(1 if table.failed else 0)


if __name__ == "__main__":
    main()
