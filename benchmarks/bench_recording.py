"""Recording benchmarks: recorder throughput, bytes per tick, loop lateness with recording, seek.

Bytes per tick are all-in: the file's size over the telemetry ticks of a recorded flight with
what the bus carries beside telemetry (status at 10 Hz, health at 1 Hz) and the derived 3D
channels (transforms at 32 Hz, the scene every second), chunks closed every 0.9 s of log time as
a live session closes them, message indexes included. Seek is measured with helilab's reader
and, when node and the test's npm packages are there, with Foxglove Studio's (``@mcap/core``).

The flood row runs ``helilab record`` on a router while two clients put ``cmd/joystick`` at
10 kHz each and samples the recorder's resident memory once a second; it prints the load (the
floods' rates, the machine's load average) beside it.

Run: ``python benchmarks/bench_recording.py [--quick] [--flood-s S] [--flood-only]``; prints a table.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import re
import threading
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mcap.reader import make_reader  # noqa: E402

from backend.bus.messages import to_json  # noqa: E402
from backend.bus.telemetry import pack_telemetry  # noqa: E402
from backend.foxglove.rig import rig_channels  # noqa: E402
from plant.params import HeliParams  # noqa: E402
from backend.sim.runs import run  # noqa: E402
from backend.control.designs import load_design  # noqa: E402
from backend.recording.writer import McapRecorder  # noqa: E402
from backend.sim.scenarios import SCENARIOS  # noqa: E402
from plant.sim.simulator import SimConfig  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402

KEY = "helilab/default/telemetry"
JOYSTICK = "helilab/default/cmd/joystick"
SPAWN = mp.get_context("spawn")      # a forked child would inherit this process's Zenoh runtime
STUDIO = Path(__file__).resolve().parent.parent / "tests" / "recording"
STATUS = to_json({"seq": 0, "armed": True, "faults": [], "mode": "lqr_i", "estimator": "full", "deadman": False,
                  "rate_hz": 500.0, "last_error": ""})
HEALTH = to_json({"period_ms": 2.0, "rate_hz": 500.0, "lateness_p50_ms": 0.002, "lateness_p99_ms": 0.01,
                  "lateness_max_ms": 0.2, "cost_p50_ms": 0.05, "cost_p99_ms": 0.09, "overruns": 0, "ticks": 0})


def record(path: Path, payloads: list[bytes], n: int, everything: bool) -> McapRecorder:
    """``n`` ticks at 500 Hz (payloads cycled) into ``path``; with the other channels when ``everything``."""
    derive = rig_channels(HeliParams(), "default") if everything else None
    rec = McapRecorder(path, "default", {"rig": "default"}, derive=derive)
    base = time.time_ns()
    for k in range(n):
        ns = base + k * 2_000_000
        rec.put(KEY, payloads[k % len(payloads)], log_ns=ns)        # as the recorder: published at its log time
        if everything and k % 50 == 0:
            rec.put("helilab/default/status", STATUS, log_ns=ns)
        if everything and k % 500 == 0:
            rec.put("helilab/default/health", HEALTH, log_ns=ns)
    rec.close()
    return rec


def flight_payloads(seconds: float) -> list[bytes]:
    """Telemetry of a real closed-loop flight (LQR + I, observer, quantised encoders)."""
    d = load_design(patch={"mode": "lqr_i", "estimator": "full"})
    log = run(d, SCENARIOS["joystick_script"], SimConfig(noise_std=(2e-4, 2e-4, 2e-4)), duration=seconds)
    return [pack_telemetry(float(log.t[k]), k, int(log.flags[k]), log.y[k].tolist(), log.xhat[k].tolist(),
                           log.r[k].tolist(), log.volts[k].tolist(), "lqr_i", "full", True)
            for k in range(len(log.t))]


def throughput(payloads: list[bytes], tmp: Path, everything: bool) -> tuple[float, float]:
    """(messages per second the recorder writes, file bytes per telemetry tick)."""
    path = tmp / f"tp-{everything}.mcap"
    t0 = time.perf_counter()
    rec = record(path, payloads, len(payloads), everything)
    wall = time.perf_counter() - t0
    return rec.messages / wall, path.stat().st_size / len(payloads)


def one_hour_file(payloads: list[bytes], tmp: Path, hours: float) -> Path:
    path = tmp / "hour.mcap"
    record(path, payloads, int(hours * 3600 * 500), True)
    return path


def studio_seek_ms(path: Path, trials: int = 20) -> dict | None:
    """Seek with Studio's reader (node, @mcap/core); None when node or the packages are missing."""
    node = shutil.which("node")
    if node is None or not (STUDIO / "node_modules" / "@mcap" / "core").is_dir():
        return None
    out = subprocess.run([node, str(STUDIO / "studio_read.mjs"), "--seek", str(trials), str(path)],
                         capture_output=True, text=True, check=True, timeout=600)
    return json.loads(out.stdout)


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


def _flood(endpoint: str, seconds: float, rate_hz: float, sent) -> None:
    """One client putting joystick commands at ``rate_hz`` for ``seconds``; ``sent``: how many."""
    from backend.bus.session import open_session

    with open_session("client", connect=[endpoint]) as s:
        pub = s.declare_publisher(JOYSTICK)
        period, t0, k = 1.0 / rate_hz, time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            pub.put(b'{"x": 0.2, "y": -0.1, "held": true}')
            k += 1
            if k % 50 == 0:
                ahead = t0 + k * period - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
        sent.value = k


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        return int(re.search(r"VmRSS:\s+(\d+)", fh.read()).group(1)) / 1024


def flood_rss(seconds: float, tmp: Path) -> dict:
    """The recorder's RSS [MB] through ``seconds`` of two 10 kHz joystick floods while it records."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    rec = helilab("record", "--connect", ep, "--out", str(tmp / "flood"))
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(rec.stdout), daemon=True).start()
    sent = [SPAWN.Value("q", 0) for _ in range(2)]
    try:
        deadline = time.monotonic() + 60
        while not any("writing" in ln for ln in lines) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        floods = [SPAWN.Process(target=_flood, args=(ep, seconds, 10_000.0, n)) for n in sent]
        for f in floods:
            f.start()
        samples, t0 = [], time.monotonic()
        while any(f.is_alive() for f in floods):
            samples.append(rss_mb(rec.pid))
            time.sleep(1.0)
        wall = time.monotonic() - t0
        for f in floods:
            f.join()
        load = os.getloadavg()[0]
    finally:
        log = stop(rec, timeout=60)
        stop(router)
    time.sleep(0.5)                  # the reader thread has the last lines
    written = re.search(r"(\d+) messages in", "".join(lines) + log)
    half = samples[len(samples) // 2:]
    return {"start": samples[0], "end": samples[-1], "max": max(samples), "second_half": max(half) - min(half),
            "rate": sum(n.value for n in sent) / wall, "load": load, "written": int(written.group(1)) if written else -1,
            "sent": sum(n.value for n in sent)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--flood-s", type=float, default=120.0, help="length of the flood row (a shorter try: 20)")
    ap.add_argument("--flood-only", action="store_true", help="only the flood row")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())

    def flooded():
        r = flood_rss(args.flood_s, tmp)
        yield (f"recorder RSS, {args.flood_s:.0f} s of 2 x 10 kHz cmd/joystick floods while recording",
               f"{r['start']:.0f} -> {r['end']:.0f} MB (max {r['max']:.0f}; second half moved {r['second_half']:.1f} MB)",
               "flat")
        yield ("  the load: floods' rate, messages sent / written, load average",
               f"{r['rate']:,.0f} msg/s; {r['sent']:,} / {r['written']:,}; {r['load']:.1f} on 2 cores", "")

    if args.flood_only:
        Table("Recordings").measure("recorder RSS under floods", flooded)
        return
    payloads = flight_payloads(20.0 if args.quick else 60.0)
    table = Table("Recordings")

    def writer():
        rate, per_tick = throughput(payloads, tmp, True)
        yield ("recorder throughput (all channels)", f"{rate:,.0f} msg/s",
               f"needs ~530 / 1060 msg/s: {rate / 1060:.0f}x the 1 kHz need")
        _, tel_only = throughput(payloads, tmp, False)
        yield ("bytes per telemetry tick, telemetry only", f"{tel_only:.1f} B (raw CDR {len(payloads[0])} B)", "")
        yield ("bytes per telemetry tick, all-in (status, health, 3D)", f"{per_tick:.1f} B", "<= 70 B")

    def seeking():
        hours = 0.1 if args.quick else 1.0
        t0 = time.perf_counter()
        big = one_hour_file(payloads, tmp, hours)
        write_s = time.perf_counter() - t0
        p50, worst = seek_ms(big)
        yield (f"seek in a {hours:g} h file ({big.stat().st_size / 1e6:.0f} MB, written in {write_s:.0f} s)",
               f"p50 {p50:.1f} ms, max {worst:.1f} ms", "<= 200 ms")
        studio = studio_seek_ms(big)
        yield ("the same seek with Studio's reader (@mcap/core)",
               "node or its packages missing" if studio is None else
               f"p50 {studio['p50_ms']:.1f} ms, max {studio['max_ms']:.1f} ms (open {studio['open_ms']:.0f} ms)",
               "<= 200 ms")

    def loop_cost():
        secs = 3.0 if args.quick else 6.0
        base = lateness_with_recording(False, secs, tmp)
        yield ("loop lateness p99, not recording", f"{base['lateness_p99_ms']:.3f} ms", "")
        recd = lateness_with_recording(True, secs, tmp)
        yield ("loop lateness p99, recording", f"{recd['lateness_p99_ms']:.3f} ms",
               f"{recd['lateness_p99_ms'] / max(base['lateness_p99_ms'], 1e-9):.2f}x (<= 1.2x)")

    for name, fn in (("recorder throughput", writer), ("seek", seeking), ("loop lateness", loop_cost),
                     ("recorder RSS under floods", flooded)):
        table.measure(name, fn)


if __name__ == "__main__":
    main()
