"""Bytes per telemetry tick, all-in, as the live recorder writes a flight: at most 70 B.

A minute of a simulated closed-loop flight (deterministic: the simulator's seed), its telemetry
stamped as the live recorder stamps it (:class:`backend.recording.stamps.Stamper`), with status
at 10 Hz, health at 1 Hz and the derived transforms (30 Hz) and scene, chunks closed every 0.9 s
of log time with their message indexes, as Foxglove's indexed reader needs them.
"""

from __future__ import annotations

import pytest
import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from backend.bus.messages import to_json
from backend.bus.telemetry import pack_telemetry
from backend.control.designs import load_design
from backend.foxglove.rig import rig_channels
from backend.recording.stamps import Stamper
from backend.recording.writer import McapRecorder
from backend.sim.runs import run
from backend.sim.scenarios import SCENARIOS
from plant.params import HeliParams
from plant.sim.simulator import SimConfig

RIG = "helilab/default/"
WALL = 1_797_000_000_000_000_000
STATUS = to_json({"seq": 0, "armed": True, "faults": [], "mode": "lqr_i", "estimator": "full", "deadman": False,
                  "rate_hz": 500.0, "last_error": ""})
HEALTH = to_json({"period_ms": 2.0, "rate_hz": 500.0, "lateness_p50_ms": 0.002, "lateness_p99_ms": 0.01,
                  "lateness_max_ms": 0.2, "cost_p50_ms": 0.05, "cost_p99_ms": 0.09, "overruns": 0, "ticks": 0})


@pytest.fixture(scope="module")
def minute(tmp_path_factory):
    d = load_design(patch={"mode": "lqr_i", "estimator": "full"})
    log = run(d, SCENARIOS["joystick_script"], SimConfig(noise_std=(2e-4, 2e-4, 2e-4)), duration=60.0)
    path = tmp_path_factory.mktemp("bytes") / "minute.mcap"
    rec = McapRecorder(path, "default", {"rig": "default"}, derive=rig_channels(HeliParams(), "default"))
    stamp = Stamper()
    for k in range(len(log.t)):
        now = WALL + k * 2_000_000 + (k * 7919) % 300_000          # arrival: the tick plus bus jitter
        data = pack_telemetry(float(log.t[k]), k, int(log.flags[k]), log.y[k].tolist(), log.xhat[k].tolist(),
                              log.r[k].tolist(), log.volts[k].tolist(), "lqr_i", "full", True)
        payload, log_ns, publish_ns = stamp(RIG + "telemetry", data, now)
        rec.put(RIG + "telemetry", payload, log_ns=log_ns, publish_ns=publish_ns)
        if k % 50 == 0:
            rec.put(RIG + "status", STATUS, log_ns=now)
        if k % 500 == 0:
            rec.put(RIG + "health", HEALTH, log_ns=now)
    rec.close()
    return path, len(log.t)


def test_a_minute_of_flight_costs_at_most_70_bytes_a_tick_all_in(minute):
    path, ticks = minute
    assert ticks == 30_000
    assert path.stat().st_size / ticks <= 70.0, f"{path.stat().st_size / ticks:.2f} B a tick"


def test_chunks_are_compressed_harder_than_zstds_default(minute):
    path, _ = minute
    with open(path, "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) >= 60 and all(c.compression == "zstd" for c in chunks)   # 0.9 s chunks
    ours = sum(len(c.data) for c in chunks)
    default = sum(len(zstandard.compress(zstandard.decompress(c.data, max_output_size=c.uncompressed_size)))
                  for c in chunks)
    assert ours < 0.95 * default, (ours, default)
