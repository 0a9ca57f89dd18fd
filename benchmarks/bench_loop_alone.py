"""The loop alone in its process, at normal priority, on a busy machine; prints a table.

Run: ``python benchmarks/bench_loop_alone.py [--seconds S] [--before DIR]``. Each case starts a
fresh router and ``helilab backend`` at normal priority (no ``--rt``, no ``--spin``) and reads the
loop's own ``health`` for the ticks it executed over a window:

- at rest, and the CPU of the service and of the loop process;
- while two clients flood ``cmd/joystick`` at 10 kHz each, with valid payloads, then invalid;
- with two CPU-busy processes beside it.

Every row gives the ratio to the same run's idle rate. ``--before DIR`` runs the same cases on
another checkout (an earlier commit) in the same run, side by side. The load average is printed
with each row.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.bus import keys  # noqa: E402
from backend.bus.session import open_session  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, router, stop, test_data_dir  # noqa: E402

K = keys.RigKeys("default")
RATE = 500.0
SPAWN = mp.get_context("spawn")
VALID = b'{"x": 0.1, "y": 0, "held": true}'
INVALID = b'{"x": 9, "y": 0, "held": true}'


def _flood(endpoint: str, seconds: float, rate_hz: float, payload: bytes) -> None:
    with open_session("client", connect=[endpoint]) as s:
        pub = s.declare_publisher(K.joystick)
        period, t0, k = 1.0 / rate_hz, time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            pub.put(payload)
            k += 1
            if k % 50 == 0 and (ahead := t0 + k * period - time.monotonic()) > 0:
                time.sleep(ahead)


def _busy(seconds: float) -> None:
    end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < end:
        x += 1


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def loop_pid(service: int) -> int | None:
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            spawned = b"spawn_main" in (stat.parent / "cmdline").read_bytes()
        except (OSError, ValueError):
            continue
        if ppid == service and spawned:
            return int(stat.parent.name)
    return None


class Rig:
    """A router and a backend from checkout ``repo`` at normal priority, and a client."""

    def __init__(self, repo: Path) -> None:
        self.router, self.endpoint = router()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "HELILAB_DATA": test_data_dir(), "PYTHONPATH": str(repo)}
        self.backend = subprocess.Popen([sys.executable, "-m", "backend.cli", "backend", "--connect", self.endpoint],
                                        cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.client = Client(self.endpoint)
        self.health: list[tuple[float, dict]] = []
        self._sub = self.client.session.declare_subscriber(
            K.health, lambda s: self.health.append((time.monotonic(), json.loads(s.payload.to_bytes()))))
        self.client.wait_alive(120)
        time.sleep(5.0)                               # a full health window after start-up

    def window(self, seconds: float) -> dict:
        """Ticks executed (fraction of the deadlines), lateness and CPU over the next ``seconds``."""
        time.sleep(1.1)
        pids = {"service": self.backend.pid, "loop": loop_pid(self.backend.pid)}
        c0 = {n: cpu_seconds(p) for n, p in pids.items() if p}
        t0, h0 = self.health[-1]
        time.sleep(seconds)
        t1, h1 = self.health[-1]
        c1 = {n: cpu_seconds(p) for n, p in pids.items() if p}
        return {"executed": (h1["ticks"] - h0["ticks"]) / ((t1 - t0) * RATE), "p99": h1["lateness_p99_ms"],
                "cost": h1["cost_p50_ms"], "cpu": {n: (c1[n] - c0[n]) / (t1 - t0) for n in c0},
                "load": os.getloadavg()[0]}

    def close(self) -> None:
        self._sub.undeclare()
        self.client.close()
        stop(self.backend)
        stop(self.router)


def with_procs(rig: Rig, seconds: float, procs: list) -> dict:
    for p in procs:
        p.start()
    try:
        time.sleep(5.0)                               # the lateness window holds only loaded ticks
        return rig.window(seconds)
    finally:
        for p in procs:
            p.terminate()
            p.join(10)


def cases(repo: Path, seconds: float) -> dict[str, dict]:
    out = {}
    rig = Rig(repo)
    try:
        out["idle"] = rig.window(seconds)
        for name, payload in (("valid", VALID), ("invalid", INVALID)):
            out[name] = with_procs(rig, seconds, [SPAWN.Process(target=_flood, args=(rig.endpoint, seconds + 9,
                                                                                   10_000.0, payload))
                                                  for _ in range(2)])
        out["busy"] = with_procs(rig, seconds, [SPAWN.Process(target=_busy, args=(seconds + 9,)) for _ in range(2)])
    finally:
        rig.close()
    return out


def describe(r: dict, idle: dict) -> str:
    cpu = ", ".join(f"{n} {v:.0%}" for n, v in r["cpu"].items())
    return (f"{r['executed']:.1%} ({r['executed'] / idle['executed']:.3f}x idle), p99 {r['p99']:.2f} ms "
            f"({r['p99'] / max(idle['p99'], 1e-6):.1f}x), CPU {cpu}, load {r['load']:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="the window of each case")
    ap.add_argument("--before", type=Path, default=None, help="another checkout, measured in the same run")
    args = ap.parse_args()
    here = Path(__file__).resolve().parent.parent
    runs = [("now", here)] + ([("before", args.before.resolve())] if args.before else [])
    table = Table(f"the loop at normal priority, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f} at start")
    targets = {"idle": "", "valid": ">= 0.99x idle", "invalid": ">= 0.99x idle", "busy": ">= 0.99x idle, p99 <= 1.5x"}
    labels = {"idle": "at rest", "valid": "2 x 10 kHz valid joystick floods",
              "invalid": "2 x 10 kHz invalid joystick floods", "busy": "two CPU-busy processes beside it"}
    for tag, repo in runs:
        res = cases(repo, args.seconds)
        idle = res["idle"]
        for name, r in res.items():
            table.row(f"{tag}: {labels[name]}", describe(r, idle), targets[name])
        table.row(f"{tag}: loop's cost per tick (p50)", f"{idle['cost'] * 1e3:.0f} us", "")


if __name__ == "__main__":
    main()
