"""Headless closed-loop runs: the pipeline against the simulated plant, as fast as it computes.

Used by ``helilab sim``, the tests and the benchmarks; the real-time loop runs the same
pipeline with a clock around it.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.control.signals import REFERENCE_NAMES
from backend.control.designs import LabDesign
from backend.control.manoeuvres import Manoeuvres
from backend.control.safety import SoftLimits, limit_reference
from backend.control.metrics import StepMetrics, step_metrics
from backend.control.pipeline import Pipeline
from backend.sim.scenarios import STEP_TIME, Scenario
from plant.io.sim_plant import SimPlant
from plant.signals import E, INPUT, OUTPUT, STATE
from plant.params import HeliParams
from plant.sim.simulator import SimConfig, rest_state

Array = NDArray[np.float64]


@dataclass
class RunLog:
    """Arrays at the loop rate: t (n,), x true (n, 6), y (n, 3), xhat (n, 6), r (n, 6) as the
    controller got it (after the table logic), volts (n, 2), flags (n,), armed (n,); and the
    manoeuvres' events as (t [s], event)."""

    t: Array
    x: Array
    y: Array
    xhat: Array
    r: Array
    volts: Array
    flags: NDArray[np.int64]
    armed: NDArray[np.bool_]
    events: list[tuple[float, dict[str, Any]]] = field(default_factory=list)

    def write_csv(self, path: str | Path) -> None:
        header = (["t"] + list(STATE.names) + [f"y_{n}" for n in OUTPUT.names]
                  + [f"xhat_{n}" for n in STATE.names] + list(REFERENCE_NAMES) + list(INPUT.names) + ["flags"])
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            data = np.column_stack([self.t, self.x, self.y, self.xhat, self.r, self.volts, self.flags])
            for row in data:
                w.writerow([f"{v:.9g}" for v in row])


def run(design: LabDesign, scenario: Scenario, sim_config: SimConfig = SimConfig(),
        duration: float | None = None, plant_params: HeliParams | None = None) -> RunLog:
    """Fly ``scenario`` with ``design`` (its mode and estimator) on the simulator.

    ``plant_params`` simulates a rig other than the one designed for (model mismatch).
    """
    cfg, dt = design.config, design.dt
    prm = plant_params if plant_params is not None else design.params
    n = int(round((duration if duration is not None else scenario.duration) / dt))
    plant = SimPlant(prm, dt, sim_config)
    if scenario.start == "hover":
        plant.sim.reset(np.zeros(6), motors=(prm.v_s_star / 2, prm.v_s_star / 2))
    else:
        plant.sim.reset(rest_state(prm))
    pipe = Pipeline(design)
    pipe.arm()
    x_true = plant.sim.state
    pipe.estimator.reset(x_true)
    pipe.xhat = x_true
    if scenario.start == "hover":
        pipe.w_prev = np.zeros(2)
    log = RunLog(np.arange(n) * dt, np.empty((n, 6)), np.empty((n, 3)), np.empty((n, 6)),
                 np.empty((n, 6)), np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty(n, dtype=bool))
    manoeuvres, pending = Manoeuvres(design.params), list(scenario.manoeuvres)
    limits = SoftLimits.of(design.params)
    for k in range(n):
        t = k * dt
        log.x[k] = plant.sim.state_list()
        y = plant.read()
        while pending and pending[0][0] <= t:       # as the loop's drain: before the reference
            log.events.append((t, manoeuvres.command(pending.pop(0)[1], t, pipe.xhat, pipe.mode, pipe.armed)))
        # the operator's reference, limited as the loop limits commands (CommandState.reference)
        r_op = limit_reference(scenario.reference(t, cfg), limits, float(pipe.xhat[E]))
        step = manoeuvres.reference(t, r_op, pipe.xhat, pipe.mode, pipe.armed)
        log.events += [(t, ev) for ev in step.events]
        if step.disarm:
            pipe.disarm()
        out = pipe.tick(y, step.r)
        plant.write(out.volts)
        log.y[k], log.xhat[k], log.r[k], log.volts[k], log.flags[k] = y, out.xhat, out.r, out.volts, out.flags
        log.armed[k] = pipe.armed
    return log


def scenario_metrics(log: RunLog, scenario: Scenario) -> dict[str, StepMetrics]:
    """Step metrics of every tracked signal of the scenario, on the true state."""
    return {tr.name: step_metrics(log.t, log.x[:, tr.state], log.r[:, tr.ref], STEP_TIME)
            for tr in scenario.tracked}
