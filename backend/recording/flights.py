"""Simulated identification flights, written as recordings the way a live session writes them.

A flight is the pipeline flying the simulator headless (:func:`backend.sim.runs.run`) through a
scripted joystick on the lab's Part 2 loops (PD pitch, P travel rate, PID elevation): a climb
off the table, then stick steps held for random times (travel-rate steps to both sides, each
followed by its opposite, which swing the pitch) over a slow elevation sweep around hover. Its telemetry goes through the recorder's own writer
(:class:`backend.recording.writer.McapRecorder`) with the loop's tick times as log times, as
fast as it computes. The tests and the benchmark of :mod:`backend.recording.identify` fly these,
with a rig whose true parameters differ from the rig file's.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np

from backend.bus import keys
from backend.bus.telemetry import pack_telemetry
from backend.control.config import LabConfig
from backend.control.controllers import joystick_reference
from backend.control.designs import design_lab
from backend.recording.writer import McapRecorder
from backend.sim.runs import RunLog, run
from backend.sim.scenarios import Scenario
from plant.params import HeliParams
from plant.sim.simulator import SimConfig

CLIMB_S = 4.0          # s: the climb off the table to hover before the steps begin
SWEEP_PERIOD_S = 11.0  # s, the elevation sweep's period
SWEEP_STICK = 0.9      # stick deflection of the sweep (y): e_c within +-0.31 rad


def stick_script(duration: float, seed: int) -> list[tuple[float, float]]:
    """(time [s], x) stick steps after the climb: travel-rate doublets of random size and length.

    Each step (x in +-[0.3, 0.9], held 1-3 s) is followed by the opposite step for as long,
    then a pause of 0-1 s, so the travel rate swings both ways and the pitch with it.
    """
    rng = np.random.default_rng(seed)
    steps: list[tuple[float, float]] = [(0.0, 0.0)]
    t = CLIMB_S
    while t < duration:
        x = float(rng.uniform(0.3, 0.9) * rng.choice((-1.0, 1.0)))
        hold = float(rng.uniform(1.0, 3.0))
        steps += [(t, x), (t + hold, -x), (t + 2 * hold, 0.0)]
        t += 2 * hold + float(rng.uniform(0.0, 1.0))
    return steps


def flight_scenario(duration: float, seed: int) -> Scenario:
    """The identification flight as a scenario of :mod:`backend.sim.scenarios` (from the table)."""
    script = stick_script(duration, seed)
    phase = float(np.random.default_rng(seed + 1).uniform(0.0, 2.0 * math.pi))

    def reference(t: float, cfg: LabConfig) -> np.ndarray:
        jx = jy = 0.0
        for t0, x in script:
            if t >= t0:
                jx = x
        if t >= CLIMB_S:       # the elevation sweep: stick forward first (climb), then back
            w = 2 * math.pi / SWEEP_PERIOD_S
            jy = -SWEEP_STICK * math.sin(w * (t - CLIMB_S)) * (0.75 + 0.25 * math.cos(0.37 * w * t + phase))
        return joystick_reference(cfg.mode, jx, jy, cfg.joystick, cfg.feedforward)

    return Scenario("identification", "climb, travel-rate doublets over an elevation sweep", ("pd",),
                    "table", duration, reference)


def fly(rig: HeliParams, true_rig: HeliParams, sim: SimConfig, duration: float = 60.0, seed: int = 0,
        mode: str = "pd") -> RunLog:
    """Fly the identification flight with the design for ``rig`` on a simulated ``true_rig``."""
    cfg = LabConfig().updated({"mode": mode})
    return run(design_lab(rig, cfg), flight_scenario(duration, seed), sim, duration, true_rig)


def write_recording(log: RunLog, path: Path, rig: HeliParams, mode: str = "pd",
                    estimator: str = "derivative") -> Path:
    """The run's telemetry as a recording at ``path`` (which must not exist), one message a tick."""
    key = keys.RigKeys(rig.name).telemetry
    dt = float(log.t[1] - log.t[0]) if len(log.t) > 1 else 0.002
    meta = {"rig": rig.name, "params": json.dumps(rig.derived()), "config": json.dumps({"mode": mode}),
            "start_time": _dt.datetime.now(_dt.timezone.utc).isoformat(), "operator": "simulated flight"}
    rec = McapRecorder(path, rig.name, meta)
    base = 1_700_000_000 * 10**9
    try:
        for k in range(len(log.t)):
            tick = int(round(k * dt * 1e9))
            payload = pack_telemetry(float(log.t[k]), k, int(log.flags[k]), log.y[k], log.xhat[k], log.r[k],
                                     log.volts[k], mode, estimator, bool(log.armed[k]))
            rec.put(key, payload, log_ns=base + tick)     # publish time: the log time (t is in the payload)
    finally:
        rec.close()
    return Path(path)
