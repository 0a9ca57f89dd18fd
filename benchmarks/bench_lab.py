"""A lab of rigs: loop lateness with N rigs on this machine vs one, a cut link's detection and recovery,
telemetry and the stick across two routers vs one. Prints a table.

Run: ``python benchmarks/bench_lab.py [--quick] [--only lateness|link|hops]``. Everything runs on
this machine: the whole lab of ``helilab lab up --rigs N`` (router with access control, backends
with leases, recorders, lease authority, index, one console a rig) for the lateness rows; two
routers on two loopback addresses (``helilab lab router``), the rig PC's link through a TCP
proxy, for the link and hop rows.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.access.acl import LabAccess  # noqa: E402
from backend.bus.keys import ALIVE_ANY, RigKeys  # noqa: E402
from backend.bus.session import open_session  # noqa: E402
from backend.bus.telemetry import unpack_telemetry  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.lab.proxy import LinkProxy  # noqa: E402
from tests.labproc import free_port, helilab, stop, wait_for  # noqa: E402

LOBBY, PC = "127.0.0.2", "127.0.0.3"


def lab_lateness(n: int, seconds: float) -> list[dict]:
    """Each rig's health over ``seconds`` of a ``lab up --rigs n`` lab, after a full 5 s window."""
    data = Path(tempfile.mkdtemp())
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = helilab("lab", "up", "--rigs", str(n), "--data", str(data), "--listen", ep,
                   "--console-port", str(free_port()), "--lobby-port", str(free_port()))
    rigs = [f"rig{i}" for i in range(1, n + 1)]
    try:
        wait_for(lambda: (data / "lab-access.json").exists(), 60, "the lab's access file")
        import socket

        port = int(ep.rsplit(":", 1)[1])
        wait_for(lambda: socket.socket().connect_ex(("127.0.0.1", port)) == 0, 120, "the lab router")
        access = LabAccess.load(data / "lab-access.json")
        health: dict[str, list] = {r: [] for r in rigs}
        with open_session("client", connect=[ep], auth=access.credentials("observer")) as s:
            subs = [s.declare_subscriber(RigKeys(r).health, lambda x, r=r: health[r].append(json.loads(x.payload.to_bytes())))
                    for r in rigs]
            wait_for(lambda: all(health.values()), 400, "every rig's health")
            time.sleep(5.5)
            first = {r: health[r][-1] for r in rigs}
            time.sleep(seconds)
            out = [{**health[r][-1], "overruns": health[r][-1]["overruns"] - first[r]["overruns"],
                    "ticks": health[r][-1]["ticks"] - first[r]["ticks"]} for r in rigs]
            for sub in subs:
                sub.undeclare()
        return out
    finally:
        stop(proc, timeout=60)


class Network:
    """Two hosts' routers (the lab router and a rig PC's), the PC's link direct or through a proxy (the
    benchmark's own process: it costs the measuring threads), one backend there."""

    def __init__(self, proxied: bool = True) -> None:
        d = Path(tempfile.mkdtemp())
        self.ports = {"lobby": free_port(), "pc1": free_port()}
        proxy_port = free_port()
        (d / "lab.toml").write_text(
            f'[lab]\nname = "bench"\nlobby = "lobby"\ndata = "data"\nlink_lease_s = 1.0\n\n'
            f'[[hosts]]\nname = "lobby"\naddress = "{LOBBY}"\n\n[[hosts]]\nname = "pc1"\naddress = "{PC}"\n\n'
            f'[[routers]]\nhost = "lobby"\nlisten = ["tcp/{LOBBY}:{self.ports["lobby"]}"]\n\n'
            f'[[routers]]\nhost = "pc1"\nlisten = ["tcp/{PC}:{self.ports["pc1"]}"]\n\n'
            f'[[links]]\nfrom = "pc1"\nto = "lobby"\n'
            + (f'endpoint = "tcp/127.0.0.1:{proxy_port}"\n\n' if proxied else "\n") +
            '[[rigs]]\nname = "rig1"\nhost = "pc1"\n')
        from backend.lab.config import load_lab
        from backend.lab.plan import rig_file

        lab = load_lab(d / "lab.toml")
        self.access = LabAccess.create(lab.access, ["rig1"])
        self.proxy = LinkProxy(("127.0.0.1", proxy_port), (LOBBY, self.ports["lobby"]))
        self.eps = {"lobby": f"tcp/{LOBBY}:{self.ports['lobby']}", "pc1": f"tcp/{PC}:{self.ports['pc1']}"}
        self.procs = [helilab("lab", "router", "--lab", str(d / "lab.toml"), "--host", h) for h in ("lobby", "pc1")]
        import socket

        for host, addr in (("lobby", LOBBY), ("pc1", PC)):
            wait_for(lambda: socket.socket().connect_ex((addr, self.ports[host])) == 0, 60, f"{host}'s router")
        self.procs.append(helilab("backend", "--rig", str(rig_file(lab.rigs[0], lab.data)), "--connect",
                                  self.eps["pc1"], "--lab-config", str(lab.access), "--spin"))

    def close(self) -> None:
        for p in reversed(self.procs):
            stop(p, timeout=20)
        self.proxy.close()


def link_cycles(net: Network, cycles: int, silent: bool = False) -> tuple[list[float], list[float]]:
    """Cut -> the lobby's client loses rig1's liveliness; restore -> telemetry again [s], per cycle.
    ``silent``: the link swallows bytes instead of closing (only the routers' lease notices)."""
    k = RigKeys("rig1")
    lost, back = [], []
    events: list[tuple[float, str]] = []
    last_tel = [0.0]
    with open_session("client", connect=[net.eps["lobby"]], auth=net.access.credentials("console")) as s:
        subs = [s.liveliness().declare_subscriber(ALIVE_ANY, lambda x: events.append((time.monotonic(), str(x.kind)))),
                s.declare_subscriber(k.telemetry, lambda x: last_tel.__setitem__(0, time.monotonic()))]
        wait_for(lambda: time.monotonic() - last_tel[0] < 0.2, 240, "rig1's telemetry at the lobby")
        for _ in range(cycles):
            time.sleep(1.0)
            t0 = time.monotonic()
            if silent:
                net.proxy.stalled = True
            else:
                net.proxy.cut()
            wait_for(lambda: any(t > t0 and "DELETE" in kind for t, kind in events), 15, "the rig lost")
            lost.append(min(t for t, kind in events if t > t0 and "DELETE" in kind) - t0)
            time.sleep(1.0)
            t1 = time.monotonic()
            if silent:
                net.proxy.stalled = False
            else:
                net.proxy.restore()
            wait_for(lambda: last_tel[0] > t1, 30, "the rig back")
            back.append(last_tel[0] - t1)
        for sub in subs:
            sub.undeclare()
    return lost, back


def round_trips(net: Network, where: str, n: int) -> list[float]:
    """Joystick put -> changed volts in telemetry [ms] from a console-identity client on ``where``'s router."""
    k = RigKeys("rig1")
    out: list[float] = []
    with open_session("client", connect=[net.eps[where]], auth=net.access.credentials("console")) as s:
        latest: list = [None]
        seen, want = threading.Event(), {}

        def on_tel(sample) -> None:
            tm = unpack_telemetry(sample.payload.to_bytes())
            latest[0] = tm
            if want and tm.r[0] * want["x"] > 0 and tm.u != want["before"]:
                want["t"] = time.monotonic()
                seen.set()

        sub = s.declare_subscriber(k.telemetry, on_tel)
        wait_for(lambda: latest[0] is not None, 240, "telemetry")
        s.put(k.arm, b"{}")
        end = time.monotonic() + 1.5
        while time.monotonic() < end:                         # lift off the table first
            s.put(k.reference, json.dumps({"edot_c": 0.3}).encode())
            time.sleep(0.02)
        for i in range(n):
            x = 0.5 if i % 2 == 0 else -0.5
            seen.clear()
            want.update(x=x, before=latest[0].u)
            t0 = time.monotonic()
            s.put(k.joystick, json.dumps({"x": x, "y": -0.3, "held": True, "client": "bench"}).encode())
            if seen.wait(0.2):
                out.append((want["t"] - t0) * 1e3)
            want.clear()
            time.sleep(0.02)
        s.put(k.kill, b"{}")
        sub.undeclare()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("lateness", "link", "hops"), default=None)
    args = ap.parse_args()
    want = lambda name: args.only in (None, name)  # noqa: E731
    secs = 4.0 if args.quick else 8.0
    p = lambda a, q: float(np.percentile(a, q)) if a else float("nan")  # noqa: E731
    table = Table("A lab of rigs (all on this machine)")

    def lateness():
        one = None
        for n in ((1, 4) if args.quick else (1, 4, 8)):
            h = lab_lateness(n, secs)
            p99 = [x["lateness_p99_ms"] for x in h]
            over = max(x["overruns"] / max(x["ticks"], 1) for x in h)
            one = max(p99) if n == 1 else one
            ratio = "" if n == 1 else f"worst p99 {max(p99) / max(one, 1e-9):.2f}x one rig (<= 1.5x)"
            yield (f"lab up --rigs {n}: loop lateness of every rig", f"p99 median {statistics.median(p99):.3f} ms, "
                   f"worst {max(p99):.3f} ms; worst overruns {over * 100:.3f} %", ratio)

    if want("lateness"):
        table.measure("lab lateness", lateness)

    for section in ("hops", "link"):
        if not want(section):
            continue
        net = Network(proxied=section == "link")
        try:
            if section == "hops":
                def hops():
                    n = 60 if args.quick else 200
                    same, far = [], []
                    for _ in range(4):        # alternated, so that the machine's changing load hits both
                        same += round_trips(net, "pc1", n // 4)
                        far += round_trips(net, "lobby", n // 4)
                    yield ("joystick -> volts, client on the rig's router (one router)",
                           f"p50 {p(same, 50):.2f} ms, p99 {p(same, 99):.2f} ms (n={len(same)})", "")
                    yield ("joystick -> volts, client on the lab router (two routers)",
                           f"p50 {p(far, 50):.2f} ms, p99 {p(far, 99):.2f} ms (n={len(far)})",
                           f"the added hop: p50 {p(far, 50) - p(same, 50):+.2f} ms ({p(far, 50) / max(p(same, 50), 1e-9):.2f}x)")
                table.measure("hops", hops)
            else:
                def link():
                    lost, back = link_cycles(net, 3 if args.quick else 6)
                    yield ("link cut -> the lab router's client loses the rig (liveliness)",
                           f"median {statistics.median(lost):.3f} s, max {max(lost):.3f} s (n={len(lost)})", "<= 2 s")
                    yield ("link restored -> the rig's telemetry back at the lab router",
                           f"median {statistics.median(back):.2f} s, max {max(back):.2f} s (n={len(back)})", "")
                    lost, back = link_cycles(net, 3 if args.quick else 6, silent=True)
                    yield ("link gone silent (bytes swallowed) -> rig lost, link_lease_s 1 s",
                           f"median {statistics.median(lost):.2f} s, max {max(lost):.2f} s (n={len(lost)})", "<= 2 s")
                    yield ("silent link speaking again -> telemetry back",
                           f"median {statistics.median(back):.2f} s, max {max(back):.2f} s (n={len(back)})", "")
                table.measure("link", link)
        finally:
            net.close()


if __name__ == "__main__":
    main()
