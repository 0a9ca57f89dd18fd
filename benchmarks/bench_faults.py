"""The loop under hostile load, over real processes and Zenoh on loopback; prints a table.

Run: ``python benchmarks/bench_faults.py [--quick]``. Measures, each on a fresh router and
backend (``--spin --rt``, as bench_backend.py): ticks executed and lateness p99 idle, while two
clients flood invalid joystick commands at 10 kHz each, and while 200 telemetry subscriber
sessions are attached through the router (with the router's CPU); and the time from a client
holding the stick being frozen (SIGSTOP) to the released stick in telemetry.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.bus import keys  # noqa: E402
from backend.bus.session import open_session  # noqa: E402
from benchmarks.table import print_table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402

K = keys.RigKeys("default")
RATE = 500.0
SPAWN = mp.get_context("spawn")      # a forked child would inherit this process's Zenoh runtime


def _flood(endpoint: str, seconds: float, rate_hz: float) -> None:
    """One client putting invalid joystick messages at ``rate_hz`` for ``seconds``."""
    with open_session("client", connect=[endpoint]) as s:
        pub = s.declare_publisher(K.joystick)
        period, t0, k = 1.0 / rate_hz, time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            pub.put(b'{"x": 9, "y": 0, "held": true}')
            k += 1
            if k % 50 == 0:
                ahead = t0 + k * period - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)


def _subscribers(endpoint: str, n: int, seconds: float, ready) -> None:
    """``n`` client sessions in one process, each subscribed to telemetry."""
    sessions = []
    counts = [0] * n
    try:
        for i in range(n):
            cm = open_session("client", connect=[endpoint])
            s = cm.__enter__()
            sessions.append((cm, s.declare_subscriber(K.telemetry, lambda _s, i=i: counts.__setitem__(i, counts[i] + 1))))
        ready.set()
        time.sleep(seconds)
    finally:
        for cm, sub in sessions:
            sub.undeclare()
            cm.__exit__(None, None, None)


def _holder(endpoint: str) -> None:
    """A client holding the stick at 90 Hz until it is stopped."""
    with open_session("client", connect=[endpoint]) as s:
        pub = s.declare_publisher(K.joystick)
        while True:
            pub.put(json.dumps({"x": 0.8, "y": 0.0, "held": True, "client": "frozen"}).encode())
            time.sleep(1 / 90)


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Rig:
    """Router + backend + a client recording health with arrival times."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = helilab("router", "--listen", self.endpoint)
        time.sleep(0.6)
        self.backend = helilab("backend", "--connect", self.endpoint, "--spin", "--rt")
        self.client = Client(self.endpoint)
        self.health: list[tuple[float, dict]] = []
        self._sub = self.client.session.declare_subscriber(
            K.health, lambda s: self.health.append((time.monotonic(), json.loads(s.payload.to_bytes()))))
        self.client.wait_alive()

    def window(self, seconds: float) -> dict:
        """Ticks executed (fraction of the deadlines) and lateness over the next ``seconds``."""
        time.sleep(1.1)
        t0, h0 = self.health[-1]
        time.sleep(seconds)
        t1, h1 = self.health[-1]
        ticks = h1["ticks"] - h0["ticks"]
        return {"executed": ticks / ((t1 - t0) * RATE), "p99": h1["lateness_p99_ms"], "max": h1["lateness_max_ms"],
                "stalls": h1["stalls"] - h0["stalls"], "rejected": sum(h1["rejected"].values())}

    def close(self) -> None:
        self._sub.undeclare()
        self.client.close()
        stop(self.backend)
        stop(self.router)


def flood_case(seconds: float) -> tuple[dict, dict, int]:
    rig = Rig()
    try:
        time.sleep(5.0)                      # a full health window after start-up
        idle = rig.window(seconds)
        n_events = len(rig.client.events)
        floods = [SPAWN.Process(target=_flood, args=(rig.endpoint, seconds + 8.0, 10_000.0)) for _ in range(2)]
        for f in floods:
            f.start()
        time.sleep(5.0)                      # the lateness window now holds only flooded ticks
        flooded = rig.window(seconds)
        events = sum(1 for e in list(rig.client.events)[n_events:] if e.get("event") == "rejected")
        for f in floods:
            f.join()
        return idle, flooded, events
    finally:
        rig.close()


def subscribers_case(seconds: float, n: int = 200, per_process: int = 50) -> tuple[dict, float]:
    rig = Rig()
    procs = []
    try:
        time.sleep(2.0)
        ready = [SPAWN.Event() for _ in range(n // per_process)]
        procs = [SPAWN.Process(target=_subscribers, args=(rig.endpoint, per_process, seconds + 30.0, r)) for r in ready]
        for p in procs:
            p.start()
        for r in ready:
            r.wait(60.0)
        time.sleep(5.0)
        c0, t0 = cpu_seconds(rig.router.pid), time.monotonic()
        res = rig.window(seconds)
        router_cpu = (cpu_seconds(rig.router.pid) - c0) / (time.monotonic() - t0)
        return res, router_cpu
    finally:
        for p in procs:
            p.terminate()
            p.join(10.0)
        rig.close()


def frozen_holder_case(trials: int) -> list[float]:
    """Seconds from SIGSTOP of a client holding the stick to p_c = 0 in telemetry."""
    rig = Rig()
    out = []
    try:
        rig.client.put(K.arm, {})
        for _ in range(trials):
            holder = SPAWN.Process(target=_holder, args=(rig.endpoint,))
            holder.start()
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and rig.client.latest().r[0] <= 0.1:
                time.sleep(0.01)
            time.sleep(0.5)
            os.kill(holder.pid, signal.SIGSTOP)
            t_stop = time.monotonic()
            released = threading.Event()
            while not released.is_set() and time.monotonic() - t_stop < 5.0:
                for t, tm in list(rig.client.telemetry)[-50:]:
                    if t > t_stop and tm.r[0] == 0.0:
                        out.append(t - t_stop)
                        released.set()
                        break
                time.sleep(0.005)
            os.kill(holder.pid, signal.SIGKILL)
            holder.join()
            time.sleep(0.6)
    finally:
        rig.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter windows")
    ap.add_argument("--flood-only", action="store_true", help="only the flood case")
    args = ap.parse_args()
    seconds = 3.0 if args.quick else 6.0
    idle, flooded, events = flood_case(seconds)
    if args.flood_only:
        print_table([("idle", f"{idle['executed']:.1%}, p99 {idle['p99']:.3f} ms", ""),
                     ("flood", f"{flooded['executed']:.1%}, p99 {flooded['p99']:.3f} ms, {events} events", "")])
        return
    subs, router_cpu = subscribers_case(seconds)
    released = frozen_holder_case(3 if args.quick else 5)
    rows = [
        ("500 Hz idle: ticks executed, lateness p99", f"{idle['executed']:.1%}, p99 {idle['p99']:.3f} ms, "
                                                     f"max {idle['max']:.2f} ms", ""),
        ("two clients flooding invalid joystick at 10 kHz each",
         f"{flooded['executed']:.1%}, p99 {flooded['p99']:.3f} ms ({flooded['p99'] / max(idle['p99'], 1e-6):.2f}x idle), "
         f"{flooded['stalls']} stalls", ">= 99 %, p99 <= 2x idle"),
        ("  rejected events published for the flood", f"{events} for {flooded['rejected']} rejected commands",
         "<= 10/s per key"),
        ("200 telemetry subscriber sessions through the router",
         f"{subs['executed']:.1%}, p99 {subs['p99']:.3f} ms, {subs['stalls']} stalls", ">= 99 %"),
        ("  router CPU with 200 subscribers", f"{router_cpu:.0%} of a core", ""),
        ("frozen client holding the stick -> released stick",
         f"median {sorted(released)[len(released) // 2]:.3f} s, max {max(released):.3f} s" if released else "never",
         "<= 0.5 s"),
    ]
    print_table(rows)


if __name__ == "__main__":
    main()
