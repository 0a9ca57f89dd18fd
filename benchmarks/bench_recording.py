"""Recording benchmarks: recorder throughput, bytes per tick, loop lateness with recording, seek.

Run: ``python benchmarks/bench_recording.py [--quick]``; prints a table.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mcap.reader import make_reader  # noqa: E402

from backend.bus.telemetry import pack_telemetry  # noqa: E402
from backend.sim.runs import run  # noqa: E402
from backend.control.designs import load_design  # noqa: E402
from backend.recording.writer import McapRecorder  # noqa: E402
from backend.sim.scenarios import SCENARIOS  # noqa: E402
from plant.sim.simulator import SimConfig  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402

KEY = "helilab/default/telemetry"


def flight_payloads(seconds: float) -> list[bytes]:
    """Telemetry of a real closed-loop flight (LQR + I, observer, quantised encoders)."""
    d = load_design(patch={"mode": "lqr_i", "estimator": "full"})
    log = run(d, SCENARIOS["joystick_script"], SimConfig(noise_std=(2e-4, 2e-4, 2e-4)), duration=seconds)
    return [pack_telemetry(float(log.t[k]), k, int(log.flags[k]), log.y[k].tolist(), log.xhat[k].tolist(),
                           log.r[k].tolist(), log.volts[k].tolist(), "lqr_i", "full", True)
            for k in range(len(log.t))]


def throughput(payloads: list[bytes], tmp: Path) -> tuple[float, float]:
    """(messages per second the recorder writes, compressed bytes per telemetry tick)."""
    path = tmp / "tp.mcap"
    rec = McapRecorder(path, "default", {"rig": "default"})
    t0 = time.perf_counter()
    base = time.time_ns()
    for k, p in enumerate(payloads):
        rec.put(KEY, p, log_ns=base + k * 2_000_000)
    rec.close()
    wall = time.perf_counter() - t0
    return len(payloads) / wall, path.stat().st_size / len(payloads)


def one_hour_file(payloads: list[bytes], tmp: Path, hours: float) -> Path:
    path = tmp / "hour.mcap"
    rec = McapRecorder(path, "default", {"rig": "default"})
    n = int(hours * 3600 * 500)
    base = time.time_ns()
    for k in range(n):
        rec.put(KEY, payloads[k % len(payloads)], log_ns=base + k * 2_000_000)
    rec.close()
    return path


def seek_ms(path: Path, trials: int = 20) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        st = reader.get_summary().statistics
        times = []
        for _ in range(trials):
            target = int(rng.uniform(st.message_start_time, st.message_end_time))
            t0 = time.perf_counter()
            next(iter(reader.iter_messages(starting_at=target)))
            times.append((time.perf_counter() - t0) * 1e3)
    return float(np.percentile(times, 50)), float(np.max(times))


def lateness_with_recording(record: bool, seconds: float, tmp: Path) -> dict:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    backend = helilab("backend", "--connect", ep, "--spin")
    c = Client(ep, telemetry=False)
    rec = None
    try:
        c.wait_alive()
        if record:
            rec = helilab("record", "--connect", ep, "--out", str(tmp))
        time.sleep(5.5 + seconds)
        return c.health[-1]
    finally:
        if rec is not None:
            stop(rec)
        c.close()
        stop(backend)
        stop(router)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    payloads = flight_payloads(20.0 if args.quick else 60.0)
    table = Table("Recordings")

    def writer():
        rate, per_tick = throughput(payloads, tmp)
        yield ("recorder throughput (telemetry)", f"{rate:,.0f} msg/s",
               f"needs 500 / 1000 msg/s: {rate / 1000:.0f}x the 1 kHz need")
        yield ("bytes per telemetry tick, zstd chunks", f"{per_tick:.1f} B (raw CDR {len(payloads[0])} B)", "<= 60 B")

    def seeking():
        hours = 0.1 if args.quick else 1.0
        t0 = time.perf_counter()
        big = one_hour_file(payloads, tmp, hours)
        write_s = time.perf_counter() - t0
        p50, worst = seek_ms(big)
        yield (f"seek in a {hours:g} h file ({big.stat().st_size / 1e6:.0f} MB, written in {write_s:.0f} s)",
               f"p50 {p50:.1f} ms, max {worst:.1f} ms", "<= 200 ms")

    def loop_cost():
        secs = 3.0 if args.quick else 6.0
        base = lateness_with_recording(False, secs, tmp)
        yield ("loop lateness p99, not recording", f"{base['lateness_p99_ms']:.3f} ms", "")
        recd = lateness_with_recording(True, secs, tmp)
        yield ("loop lateness p99, recording", f"{recd['lateness_p99_ms']:.3f} ms",
               f"{recd['lateness_p99_ms'] / max(base['lateness_p99_ms'], 1e-9):.2f}x (<= 1.2x)")

    for name, fn in (("recorder throughput", writer), ("seek", seeking), ("loop lateness", loop_cost)):
        table.measure(name, fn)


if __name__ == "__main__":
    main()
