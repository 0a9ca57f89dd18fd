"""Identification benchmark: accuracy and interval coverage over seeds, time per minute of flight.

Each seed flies the identification flight (:mod:`backend.recording.flights`: the Part 2 loops
with a scripted stick, from the table) on a simulated rig whose K_f is 10 % above its rig
file's, with the simulator's imbalance, friction and motor lag and Gaussian noise beside the
encoders' steps, writes it with the recorder's writer and identifies it. Rows: per parameter the
mean relative error (or the error's RMS where the true value is small), the RMS of the z scores
and the coverage of the 95 % intervals; then the time to identify a minute of recording,
reading included.

Run: ``python benchmarks/bench_identify.py [--seeds 20] [--duration 60] [--noise 5e-4]``; prints a table.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.recording.flight import read_flight  # noqa: E402
from backend.recording.flights import fly, write_recording  # noqa: E402
from backend.recording.identify import PARAMETERS, identify  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from plant.params import load_rig  # noqa: E402
from plant.sim.simulator import SimConfig  # noqa: E402

COVERAGE_TARGET = 0.80


def truth(true, sim: SimConfig) -> dict[str, float]:
    return {"K1": true.k1, "K2": true.k2, "K3": true.k3, "v_s_star": true.v_s_star,
            "pitch_imbalance": sim.pitch_bias, "friction_pitch": sim.friction[0],
            "friction_elevation": sim.friction[1], "friction_travel": sim.friction[2], "motor_lag": sim.motor_tau}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0, help="s of each flight")
    ap.add_argument("--noise", type=float, default=5e-4, help="rad of Gaussian noise on each angle")
    args = ap.parse_args()
    rig = load_rig("default")
    true = dataclasses.replace(rig, v_s_star=rig.v_s_star / 1.1)
    values: dict[str, list[tuple[float, float, bool, float]]] = {p.name: [] for p in PARAMETERS}
    fit_s, cpu_s, flight_s = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            sim = SimConfig(noise_std=(args.noise,) * 3, seed=seed)
            path = write_recording(fly(rig, true, sim, args.duration, seed=seed), Path(tmp) / f"{seed}.mcap", rig)
            t0, c0 = time.perf_counter(), time.process_time()
            fit = identify(read_flight(path), rig)
            fit_s.append(time.perf_counter() - t0)
            cpu_s.append(time.process_time() - c0)
            flight_s.append(args.duration)
            for name, v in truth(true, sim).items():
                e = fit[name]
                values[name].append((e.value, v, e.covers(v), (e.value - v) / e.stderr if e.stderr > 0 else np.nan))
            print(f"seed {seed}: {fit_s[-1]:.2f} s", file=sys.stderr, flush=True)
    t = Table(f"Identification, {args.seeds} seeds, {args.duration:.0f} s flights, noise {args.noise:g} rad, "
              "K_f 10 % above the rig file")
    for p in PARAMETERS:
        rows = values[p.name]
        est, tv = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
        cover = float(np.mean([r[2] for r in rows]))
        z = np.array([r[3] for r in rows], dtype=float)
        err = np.abs(est - tv) / abs(tv[0])
        t.row(f"{p.label} [{p.unit}], true {tv[0]:.4g}",
              f"mean |error| {100 * err.mean():.1f} %, z RMS {np.sqrt(np.nanmean(z**2)):.2f}, "
              f"covered {cover:.0%}", f"covered >= {COVERAGE_TARGET:.0%}")
    per_min = np.array(fit_s) / (np.array(flight_s) / 60.0)
    cpu_min = np.array(cpu_s) / (np.array(flight_s) / 60.0)
    t.row("identify one minute of recording (read + fit)",
          f"wall median {np.median(per_min):.2f} s (max {per_min.max():.2f} s), CPU median {np.median(cpu_min):.2f} s", "")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
