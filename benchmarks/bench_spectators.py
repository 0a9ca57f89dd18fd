"""Spectators at scale: the rig's pose updates each signed-in spectator receives, and the
console's CPU, as spectators join a flying rig; prints a table.

Run: ``python benchmarks/bench_spectators.py [--quick] [--window S]``. ``helilab up`` runs with
its sign-in, leases and access control; its admin holds the lease over the bus and weaves the
stick, so the pose changes every frame. Raw websocket clients sign in as a page does (one
process, kept on the second core as students' own machines would be) and each decodes what it
is sent, counting the rig's pose updates. In one run, side by side: 1, 10 and 50 signed-in
spectators (``--sizes``; ``--quick``: 1 and 5), each step's pose updates per client (the slowest client and
the median), the console's CPU and the loop's lateness, with the machine's load average.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.console_lab import RawSpectators, SignedLab, cpu_seconds  # noqa: E402
from benchmarks.table import Table  # noqa: E402

TARGET = 20.0          # pose updates a second each of 50 spectators receives, at least


def step(lab: SignedLab, groups: list[RawSpectators], pid: int, window: float) -> tuple[str, str, str]:
    """One row: every spectator's pose updates a second over ``window`` seconds, the console's CPU."""
    n = sum(g.n for g in groups)
    before = [c for g in groups for c in g.counts()]
    cpu0, t0 = cpu_seconds(pid), time.monotonic()
    p99 = lab.lateness_p99(max(0.0, window - 5.5))
    after = [c for g in groups for c in g.counts()]
    dt = time.monotonic() - t0
    cpu = (cpu_seconds(pid) - cpu0) / dt
    rates = [(b - a) / dt for a, b in zip(before, after)]
    slowest, median = min(rates), float(np.median(rates))
    verdict = "met" if n < 50 or slowest >= TARGET else "missed"
    return (f"{n} signed-in spectator{'s' if n > 1 else ''}: pose updates each receives",
            f"slowest {slowest:.1f}/s, median {median:.1f}/s; console CPU {cpu * 100:.0f} % of a core; "
            f"loop p99 {p99:.3f} ms (load {os.getloadavg()[0]:.1f})",
            f">= {TARGET:.0f}/s each at 50: {verdict}" if n >= 50 else "")


def run(sizes: tuple[int, ...], window: float) -> int:
    users = [f"spec{i:02d}" for i in range(sizes[-1])]
    table = Table(f"Spectators: helilab up with sign-in, the rig flying (load average {os.getloadavg()[0]:.1f} "
                  f"at the start, {os.cpu_count()} cores)")
    student_cpu = max(os.sched_getaffinity(0))
    groups: list[RawSpectators] = []
    with tempfile.TemporaryDirectory(prefix="helilab-bench-spectators-") as d:
        lab = SignedLab(Path(d), users)
        try:
            lab.fly()
            time.sleep(3)
            pid = lab.ui_pid()
            have = 0
            for n in sizes:
                group = RawSpectators(lab.url, users[have:n], cpu=student_cpu, poses=True)
                groups.append(group)
                group.wait_ready(120 + 5 * (n - have))
                have = n
                time.sleep(3)                            # their first scene and panels sent
                table.measure(f"{n} spectators", lambda: [step(lab, groups, pid, window)])
        finally:
            for g in groups:
                g.close()
            lab.close()
    print(f"load average at the end {os.getloadavg()[0]:.1f}", flush=True)
    return 1 if table.failed else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 and 5 spectators, to check it works")
    ap.add_argument("--window", type=float, default=10.0, help="seconds each step is measured over")
    ap.add_argument("--sizes", default="1,10,50", help="how many spectators each step has, rising")
    args = ap.parse_args()
    sizes = (1, 5) if args.quick else tuple(sorted(int(n) for n in args.sizes.split(",")))
    sys.exit(run(sizes, args.window))


if __name__ == "__main__":
    main()
