"""Backend benchmarks over real processes and Zenoh on loopback; prints a table.

Run: ``python benchmarks/bench_backend.py [--quick]``. Measures loop lateness at 500 Hz and
1 kHz idle and with two busy processes, joystick -> changed volts in telemetry, configuration
set -> applied, and how many simulated rigs (one backend each) two cores keep at 500 Hz.
"""

from __future__ import annotations

import argparse
import threading
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.bus import keys  # noqa: E402
from backend.bus.telemetry import unpack_telemetry  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402


def _burn(seconds: float) -> None:
    end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < end:
        x += 1


def health_after(client: Client, seconds: float) -> dict:
    """The loop's health (lateness over its 5 s window) ``seconds`` from now, with the
    overruns counted over those seconds only (the report's counter runs from start-up)."""
    first = client.health[-1]
    time.sleep(seconds)
    last = client.health[-1]
    ticks = last["ticks"] - first["ticks"]
    return {**last, "overruns": last["overruns"] - first["overruns"], "ticks": ticks}


def lateness(rate: float, load: bool, seconds: float) -> dict:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    backend = helilab("backend", "--connect", ep, "--rate", str(rate), "--spin", "--rt")
    client = Client(ep)
    burners = []
    try:
        client.wait_alive()
        time.sleep(5.5)                     # a full 5 s window after start-up
        if load:
            burners = [mp.Process(target=_burn, args=(seconds + 7,)) for _ in range(2)]
            for b in burners:
                b.start()
            time.sleep(5.5)                 # the window now holds only loaded ticks
        return health_after(client, seconds)
    finally:
        for b in burners:
            b.terminate()
        client.close()
        stop(backend)
        stop(router)


def latencies(n: int) -> tuple[list[float], list[float], list[float]]:
    """Joystick -> changed volts (round trip), one bus hop, configuration set -> applied [ms]."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    backend = helilab("backend", "--connect", ep, "--spin")
    c = Client(ep)
    try:
        c.wait_alive()
        c.put(keys.RigKeys("default").arm, {})
        c.hold(keys.RigKeys("default").reference, {"edot_c": 0.3}, 1.5)
        # the waiting side blocks on an Event: a spinning Python thread would starve the
        # Zenoh callback threads of the GIL and measure itself
        seen = threading.Event()
        want: dict = {}

        def on_tel(sample) -> None:
            tm = unpack_telemetry(sample.payload.to_bytes())
            if want and tm.r[0] * want["x"] > 0 and tm.u != want["before"]:
                want["t"] = time.monotonic()
                seen.set()

        sub = c.session.declare_subscriber(keys.RigKeys("default").telemetry, on_tel)
        joy = []
        for i in range(n):
            x = 0.5 if i % 2 == 0 else -0.5
            seen.clear()
            want.update(x=x, before=c.latest().u)
            t0 = time.monotonic()
            c.put(keys.RigKeys("default").joystick, {"x": x, "y": -0.3, "held": True})
            if seen.wait(0.2):
                joy.append((want["t"] - t0) * 1e3)
            want.clear()
            time.sleep(0.02)
        sub.undeclare()
        hop = []
        pong = threading.Event()
        stamp: list[float] = [0.0]

        def on_ping(sample) -> None:
            stamp[0] = time.monotonic()
            pong.set()

        sub = c.session.declare_subscriber("helilab/bench/ping", on_ping)
        for _ in range(n):
            pong.clear()
            t0 = time.monotonic()
            c.session.put("helilab/bench/ping", b"x")
            if pong.wait(0.2):
                hop.append((stamp[0] - t0) * 1e3 / 2)       # out to the router and back: two hops
            time.sleep(0.005)
        sub.undeclare()
        cfg, applied = [], []
        k = keys.RigKeys("default")
        for i in range(n // 2):
            # a new weight each time, as a slider gives: designed on set
            t0 = time.monotonic()
            ok, _ = c.query(k.config_set, {"set": {"lqr_i": {"q": [10 + 0.37 * i, 10, 100, 10, 100]}}})
            if ok:
                cfg.append((time.monotonic() - t0) * 1e3)
            # the console's Apply: the draft was previewed while the slider moved, then set
            patch = {"lqr_i": {"q": [60 - 0.37 * i, 10, 100, 10, 100]}}
            c.query(k.design, {"preview": patch})
            t0 = time.monotonic()
            ok, _ = c.query(k.config_set, {"set": patch})
            if ok:
                applied.append((time.monotonic() - t0) * 1e3)
        return joy, hop, cfg, applied
    finally:
        c.close()
        stop(backend)
        stop(router)


def retune_lateness(seconds: float) -> tuple[dict, dict]:
    """Loop health idle, then while a client previews and applies a new design twice a second."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    backend = helilab("backend", "--connect", ep, "--spin", "--rt")
    c = Client(ep)
    k = keys.RigKeys("default")
    try:
        c.wait_alive()
        time.sleep(5.5)
        idle = health_after(c, seconds)
        stop_flag = threading.Event()

        def retune() -> None:
            i = 0
            while not stop_flag.is_set():
                patch = {"lqr_i": {"q": [10 + 0.5 * (i % 40), 10, 100, 10, 100]}, "observer": {"scale": 15 + i % 10}}
                c.query(k.design, {"preview": patch})
                c.query(k.config_set, {"set": patch})
                i += 1
                stop_flag.wait(0.5)

        th = threading.Thread(target=retune, daemon=True)
        th.start()
        time.sleep(5.5)                      # the window now holds only retuning ticks
        busy = health_after(c, seconds)
        stop_flag.set()
        th.join(5)
        return idle, busy
    finally:
        c.close()
        stop(backend)
        stop(router)


def rigs(counts: list[int], seconds: float, extra: tuple[str, ...] = ()) -> list[tuple[int, float, float]]:
    """(n rigs, worst overrun fraction, worst lateness p99 ms) with one backend per rig."""
    out = []
    tmp = Path(tempfile.mkdtemp())
    for n in counts:
        ep = f"tcp/127.0.0.1:{free_port()}"
        router = helilab("router", "--listen", ep)
        time.sleep(0.6)
        backends, clients = [], []
        try:
            for i in range(n):
                rig = tmp / f"rig{i}.toml"
                rig.write_text(f'name = "rig{i}"\n')
                backends.append(helilab("backend", "--rig", str(rig), "--connect", ep, *extra))
            for i in range(n):
                clients.append(Client(ep, rig=f"rig{i}", telemetry=False))
            for c in clients:
                c.wait_alive(60)
            while any(not c.health for c in clients):
                time.sleep(0.2)
            time.sleep(5.5)
            first = [c.health[-1] for c in clients]
            time.sleep(seconds)
            health = [{**c.health[-1], "overruns": c.health[-1]["overruns"] - f["overruns"],
                       "ticks": c.health[-1]["ticks"] - f["ticks"]} for c, f in zip(clients, first)]
            worst_over = max(h["overruns"] / max(h["ticks"], 1) for h in health)
            worst_p99 = max(h["lateness_p99_ms"] for h in health)
            out.append((n, worst_over, worst_p99))
        finally:
            for c in clients:
                c.close()
            for b in backends:
                stop(b)
            stop(router)
        if worst_over >= 0.001:
            break
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("lateness", "round-trips", "retuning", "rigs"), default=None,
                    help="measure one section")
    args = ap.parse_args()
    secs = 3.0 if args.quick else 6.0
    table = Table("Backend (real processes over Zenoh on loopback)")
    want = lambda name: args.only in (None, name)  # noqa: E731
    idle: dict[float, float] = {}
    p = lambda a, q: float(np.percentile(a, q)) if a else float("nan")  # noqa: E731

    def late(rate: float, load: bool):
        h = lateness(rate, load, secs)
        if not load:
            idle[rate] = h["lateness_p99_ms"]
        ratio = "" if not load or rate not in idle else \
            f"p99 {h['lateness_p99_ms'] / max(idle[rate], 1e-9):.2f}x idle (<= 1.5x)"
        yield (f"lateness {rate:g} Hz, {'2 busy processes' if load else 'idle'}",
               f"p50 {h['lateness_p50_ms']:.3f} ms, p99 {h['lateness_p99_ms']:.3f} ms, "
               f"max {h['lateness_max_ms']:.2f} ms, overruns {h['overruns']}", ratio)

    for rate in (500.0, 1000.0):
        for load in (False, True):
            if want("lateness"):
                table.measure(f"lateness {rate:g} Hz", lambda rate=rate, load=load: late(rate, load))

    def round_trips():
        joy, hop, cfg, applied = latencies(60 if args.quick else 200)
        yield ("joystick put -> volts in telemetry (round trip)",
               f"p50 {p(joy, 50):.2f} ms, p99 {p(joy, 99):.2f} ms (n={len(joy)})",
               f"<= 2 ticks + 2 hops = {4 + 2 * p(hop, 50):.2f} ms")
        yield ("one bus hop via the router", f"p50 {p(hop, 50):.3f} ms, p99 {p(hop, 99):.3f} ms", "")
        yield ("configuration set -> applied, a patch not previewed",
               f"p50 {p(cfg, 50):.1f} ms, p99 {p(cfg, 99):.1f} ms (n={len(cfg)})", "")
        yield ("configuration set -> applied after its preview (Apply)",
               f"p50 {p(applied, 50):.1f} ms, p99 {p(applied, 99):.1f} ms (n={len(applied)})", "p99 <= 20 ms")

    if want("round-trips"):
        table.measure("round trips", round_trips)

    def retuning():
        quiet, busy = retune_lateness(secs)
        yield ("lateness 500 Hz, idle (same run)", f"p99 {quiet['lateness_p99_ms']:.3f} ms, "
               f"max {quiet['lateness_max_ms']:.2f} ms, overruns {quiet['overruns']}", "")
        yield ("lateness 500 Hz, retuning twice a second", f"p99 {busy['lateness_p99_ms']:.3f} ms, "
               f"max {busy['lateness_max_ms']:.2f} ms, overruns {busy['overruns']}",
               f"p99 {busy['lateness_p99_ms'] / max(quiet['lateness_p99_ms'], 1e-9):.2f}x idle (<= 1.5x)")

    if want("retuning"):
        table.measure("retuning", retuning)

    # simulated rigs sleep between ticks (no spin); --rt lets each loop preempt the rest
    for extra, label in (((), "normal priority"), (("--rt",), "--rt")):
        def many(extra=extra, label=label):
            for n, over, p99 in rigs([8, 16, 20, 24] if not args.quick else [8, 16], secs, extra):
                yield (f"{n} simulated rigs, one backend each, {label}", f"worst overruns {over * 100:.3f} %, "
                       f"worst lateness p99 {p99:.2f} ms", "< 0.1 % overruns at >= 16 rigs")
        if want("rigs"):
            table.measure(f"simulated rigs, {label}", many)


if __name__ == "__main__":
    main()
