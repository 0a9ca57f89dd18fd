"""Foxglove server benchmarks: loop lateness with the server and clients, the server's CPU per client.

Real processes on loopback: a router, the backend (``--spin``), ``helilab foxglove`` and
clients speaking the Foxglove protocol in this process, each subscribed to every channel (what
a Foxglove app with the shipped layout asks for), reading everything.

Run: ``python benchmarks/bench_foxglove.py [--quick]``; prints a table.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.table import Table  # noqa: E402
from tests.foxglove.wsclient import FoxgloveClient  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402

TICKS_PER_S = 100   # /proc CPU times are in clock ticks


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S


class Clients(threading.Thread):
    """``n`` Foxglove clients subscribed to every channel, counting the messages they get."""

    def __init__(self, port: int, n: int) -> None:
        super().__init__(daemon=True)
        self.port, self.n = port, n
        self.received = 0
        self.ready = threading.Event()
        self.done = threading.Event()

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        clients = [await FoxgloveClient.connect(self.port) for _ in range(self.n)]
        for c in clients:
            await c.until(lambda c=c: len(c.channels) >= 5, 20, "the channels")
            for i, topic in enumerate(sorted(c.channels)):
                await c.subscribe(topic, i + 1)
        self.ready.set()
        while not self.done.is_set():
            await asyncio.sleep(0.1)
            self.received = sum(len(v) for c in clients for v in c.data.values())
        for c in clients:
            await c.close()


def measure(clients: int, seconds: float) -> dict:
    """Loop health over ``seconds`` and the server's CPU share, with ``clients`` connected (-1: no server)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    backend = helilab("backend", "--connect", ep, "--spin")
    c = Client(ep, telemetry=False)
    server = readers = None
    try:
        c.wait_alive()
        if clients >= 0:
            port = free_port()
            server = helilab("foxglove", "--connect", ep, "--port", str(port))
            time.sleep(3.0)
            if clients:
                readers = Clients(port, clients)
                readers.start()
                if not readers.ready.wait(30):
                    raise TimeoutError("the clients did not subscribe")
        time.sleep(5.5)                      # the health window (5 s) holds only this configuration
        cpu0, t0, got0 = (cpu_seconds(server.pid) if server else 0.0), time.monotonic(), readers.received if readers else 0
        time.sleep(seconds)
        cpu = (cpu_seconds(server.pid) - cpu0) / (time.monotonic() - t0) if server else 0.0
        rate = ((readers.received - got0) / (time.monotonic() - t0) / clients) if readers else 0.0
        return {**c.health[-1], "cpu": cpu, "per_client_rate": rate}
    finally:
        if readers is not None:
            readers.done.set()
            readers.join(5)
        if server is not None:
            stop(server)
        c.close()
        stop(backend)
        stop(router)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    secs = 3.0 if args.quick else 6.0
    many = 3 if args.quick else 5
    table = Table("Foxglove server")
    results: dict[int, dict] = {}

    def run(n: int):
        r = results[n] = measure(n, secs)
        label = {-1: "no Foxglove server", 0: "server, no client"}.get(n, f"server, {n} client{'s' * (n > 1)}")
        extra = f", server CPU {100 * r['cpu']:.1f} % of a core" if n >= 0 else ""
        if n > 0:
            extra += f", {r['per_client_rate']:.0f} messages/s per client"
        target = ""
        if n == 1 and -1 in results:
            ratio = r["lateness_p99_ms"] / max(results[-1]["lateness_p99_ms"], 1e-9)
            target = f"{ratio:.2f}x no server (<= 1.2x)"
        yield (f"loop lateness p99, {label}", f"{r['lateness_p99_ms']:.3f} ms, {r['overruns']} overruns{extra}", target)

    for n in (-1, 0, 1, many):
        table.measure(f"{n} clients", lambda n=n: run(n))
    if 0 in results and 1 in results and many in results:
        # the first subscriber starts the bus subscription (every message of the rig); others only fan out
        first = results[1]["cpu"] - results[0]["cpu"]
        per = (results[many]["cpu"] - results[1]["cpu"]) / (many - 1)
        table.row("server CPU, the first client (the server starts listening)", f"{100 * first:.1f} % of a core", "")
        table.row("server CPU, each further client (every channel subscribed)", f"{100 * per:.2f} % of a core",
                  f"from {many} clients over one")


if __name__ == "__main__":
    main()
