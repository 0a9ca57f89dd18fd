"""The HIL adapter on the emulated board, and the calibration's accuracy; prints a table.

Run: ``python benchmarks/bench_hil.py [--quick]``. Measures, each on a fresh router and
``helilab backend --plant hil --hil-emulator --rt`` (real processes over Zenoh on loopback):

- loop lateness p50/p99 and overruns at 500 Hz and 1 kHz, the loop paced by the emulated
  board's clock through the real adapter (a paced tick's lateness is its start against its board
  sample's time: negative while the tick waits on the board);
- the time from a stalled loop process (SIGSTOP) to 0 V at the emulated board's outputs: the
  board logs when its watchdog put them to 0 V, on the same monotonic clock as the SIGSTOP;
- the calibration's accuracy over 20 seeds: each a rig whose true V_s* (6.5-7.74 V) and pitch
  imbalance (1-4 mN m) differ from its file, with noise on; the pilot's law flies the pipeline
  and simulator faster than real time and the wizard's own measurement code reads V_s* and trim.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.bus import keys  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, helilab, router, stop  # noqa: E402

K = keys.RigKeys("default")
EXPIRED = re.compile(r"watchdog expired (\d+) ms after its last reload; analog outputs now \[([-0-9., ]+)\] V "
                     r"\(from clock ([0-9.]+) s\)")


class HilRig:
    """Router + the backend on the emulated board + a client recording health."""

    def __init__(self, rate: float) -> None:
        self.router, self.endpoint = router()
        self.backend = helilab("backend", "--connect", self.endpoint, "--plant", "hil", "--hil-emulator",
                               "--rate", f"{rate:g}", "--rt")
        try:
            self.client = Client(self.endpoint)
            self.health: list[tuple[float, dict]] = []
            self._sub = self.client.session.declare_subscriber(
                K.health, lambda s: self.health.append((time.monotonic(), json.loads(s.payload.to_bytes()))))
            self.client.wait_alive(60)
        except BaseException:
            stop(self.backend)
            stop(self.router)
            raise

    def window(self, seconds: float) -> dict:
        time.sleep(1.1)
        _, h0 = self.health[-1]
        time.sleep(seconds)
        _, h1 = self.health[-1]
        ticks, over = h1["ticks"] - h0["ticks"], h1["overruns"] - h0["overruns"]
        return {"p50": h1["lateness_p50_ms"], "p99": h1["lateness_p99_ms"], "max": h1["lateness_max_ms"],
                "overruns": over, "ticks": ticks, "stalls": h1["stalls"] - h0["stalls"], "seconds": seconds}

    def close(self) -> str:
        self._sub.undeclare()
        self.client.close()
        out = stop(self.backend)
        stop(self.router)
        return out


def loop_process(backend_pid: int) -> int:
    pids = []
    for task in Path(f"/proc/{backend_pid}/task").iterdir():
        pids += [int(t) for t in (task / "children").read_text().split()]
    loops = [p for p in pids if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(loops) == 1, pids
    return loops[0]


def lateness_rows(rate: float, seconds: float):
    rig = HilRig(rate)
    try:
        time.sleep(5.0)                    # a full health window after start-up
        w = rig.window(seconds)
    finally:
        rig.close()
    yield (f"{rate:g} Hz on the emulated board: lateness, overruns",
           f"p50 {w['p50']:.3f} ms, p99 {w['p99']:.3f} ms, max {w['max']:.2f} ms; {w['overruns']} overruns "
           f"in {w['ticks'] + w['overruns']} samples ({w['seconds']:.0f} s), {w['stalls']} stalls", "")


def stall_rows(trials: int):
    rig = HilRig(500.0)
    stops: list[float] = []
    try:
        rig.client.put(K.arm, {})
        time.sleep(2.0)
        pid = loop_process(rig.backend.pid)
        for _ in range(trials):
            rig.client.put(K.arm, {})      # Arm clears the latch and the board's watchdog
            time.sleep(1.5)
            os.kill(pid, signal.SIGSTOP)
            stops.append(time.monotonic())
            time.sleep(0.4)
            os.kill(pid, signal.SIGCONT)
            time.sleep(1.0)
    finally:
        out = rig.close()
    expired = [(float(m.group(3)), m.group(2)) for m in EXPIRED.finditer(out)]
    delays = []
    for t_stop in stops:                   # each stop's expiry: the first one after it
        after = [(t, v) for t, v in expired if t >= t_stop - 0.2]
        if after:
            t, volts = after[0]
            delays.append((t - t_stop, volts))
    if not delays:
        raise RuntimeError(f"no watchdog expiry logged; backend said: {out[-400:]}")
    ms = sorted(d * 1e3 for d, _ in delays)
    zero = all(all(float(v) == 0.0 for v in volts.split(",")) for _, volts in delays)
    yield ("loop SIGSTOPped -> 0 V at the emulated board's outputs",
           f"median {ms[len(ms) // 2]:.1f} ms, max {ms[-1]:.1f} ms over {len(ms)} stops"
           f"{', outputs 0.0 V' if zero else ', NOT 0 V'}", "<= 100 ms (the watchdog)")


def calibration_rows(seeds: int):
    from plant.params import load_rig
    from tests.runtime.calib_pilot import calibrate_offline

    rig = load_rig()
    rng = np.random.default_rng(2026)
    vs_err, trim_err = [], []
    t0 = time.monotonic()
    for seed in range(seeds):
        vs_true, bias = float(rng.uniform(6.5, 7.74)), float(rng.uniform(1e-3, 4e-3))
        truth = replace(rig, v_s_star=vs_true)
        got = calibrate_offline(rig, truth, bias, 0.0015, seed)
        vs_err.append(abs(got["v_s_star"] / vs_true - 1))
        trim_err.append(abs(got["v_d_trim"] / (bias / truth.l1) - 1))
    wall = time.monotonic() - t0
    yield (f"calibration over {seeds} seeds: V_s* error (noise 1.5 mrad)",
           f"mean {np.mean(vs_err):.2%}, max {np.max(vs_err):.2%}", "<= 1 %")
    yield ("  pitch trim error, the same flights",
           f"mean {np.mean(trim_err):.2%}, max {np.max(trim_err):.2%} ({wall:.0f} s for all)", "<= 10 %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter windows, fewer stops and seeds")
    ap.add_argument("--only", choices=("board", "calibration"), default=None,
                    help="only the board's rows (real processes) or only the calibration's (offline)")
    args = ap.parse_args()
    seconds = 4.0 if args.quick else 8.0
    table = Table("HIL adapter on the emulated board, and calibration")
    if args.only != "calibration":
        for rate in (500.0, 1000.0):
            table.measure(f"{rate:g} Hz on the emulated board", lambda rate=rate: lateness_rows(rate, seconds))
        table.measure("loop SIGSTOPped -> 0 V at the board", lambda: stall_rows(3 if args.quick else 5))
    if args.only != "board":
        table.measure("calibration over seeds", lambda: calibration_rows(5 if args.quick else 20))


if __name__ == "__main__":
    main()
