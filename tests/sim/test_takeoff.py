"""Take-off, landing and the travel-rate limit on the nonlinear simulator, every effect on."""

import dataclasses
import functools

import numpy as np
import pytest

from backend.control.config import LabConfig
from backend.control.designs import design_lab
from backend.control.pipeline import LIFT_BAND
from backend.sim.runs import run
from backend.sim.scenarios import SCENARIOS, TABLE_WAIT_SCRIPT
from plant.signals import E, EDOT, LAM, LAMDOT, P
from plant.sim.simulator import SimConfig

# one design per rig and configuration for the module (tests fly the same ones in several scenarios)
designed = functools.lru_cache(maxsize=None)(design_lab)

MAX_SATURATED_S = 0.5
PEAK_PITCH = 0.8          # of the pitch stop


def fly(rig, mode, scenario):
    """Fly a scenario with the default simulator (saturation, quantisation, stops, imbalance,
    motor lag, friction)."""
    d = designed(rig, LabConfig().updated({"mode": mode}))
    return run(d, SCENARIOS[scenario], SimConfig()), d.dt


def saturated_s(log, rig, window):
    sat = np.any(np.abs(log.volts[window]) >= rig.v_max - 1e-9, axis=1)
    return float(np.sum(sat)) * (log.t[1] - log.t[0])


def event_time(log, name, state):
    return next(t for t, ev in log.events if ev["name"] == name and ev["state"] == state)


@pytest.mark.parametrize("mode", ["lqr_i", "lqr", "pd"])
def test_takeoff_manoeuvre_reaches_hover_without_the_pitch_stop_and_land_disarms(rig, mode):
    log, dt = fly(rig, mode, "takeoff_land")
    t_up = event_time(log, "takeoff", "done")
    takeoff = log.t <= t_up
    assert np.max(np.abs(log.x[:, P])) < PEAK_PITCH * rig.pitch_limit
    assert saturated_s(log, rig, takeoff) <= MAX_SATURATED_S
    k_up = int(round(t_up / dt))
    assert abs(log.x[k_up, E]) < np.radians(2.5)                 # at hover, e = 0
    # landing: back on the table, disarmed by the manoeuvre, 0 V from then on
    t_down = event_time(log, "land", "done")
    after = log.t > t_down
    assert np.all(~log.armed[after]) and np.all(log.volts[after] == 0.0)
    assert log.x[-1, E] == pytest.approx(rig.e_min, abs=1e-9)
    landing = (log.t > 14.0) & (log.t <= t_down)
    assert np.min(log.x[landing, EDOT]) > -0.2                   # a gentle descent, no drop
    assert not any(ev["state"] == "cancelled" for _, ev in log.events)


@pytest.mark.parametrize("mode", ["lqr_i", "lqr"])
def test_armed_on_the_table_with_the_stick_over_the_rig_waits_then_lifts_off_level(rig, mode):
    """The students' case: armed on the table, stick held right, then a climb on the stick."""
    log, dt = fly(rig, mode, "table_wait")
    t_climb = TABLE_WAIT_SCRIPT[1][0]
    waiting = log.t < t_climb
    assert np.all(log.x[waiting, E] < rig.e_min + LIFT_BAND)          # still on the table
    assert np.max(np.abs(log.x[waiting, LAM])) < np.radians(0.5)       # no creeping travel
    assert np.max(np.abs(log.x[waiting, P])) < np.radians(2.0)        # no pitch against the table
    vd = log.volts[waiting, 0] - log.volts[waiting, 1]
    assert np.max(np.abs(vd)) < 0.2 and np.max(np.abs(log.volts[waiting])) < rig.v_max   # none pinned
    assert np.max(np.abs(log.x[:, P])) < PEAK_PITCH * rig.pitch_limit
    assert saturated_s(log, rig, ~waiting) <= MAX_SATURATED_S
    tail = log.t > log.t[-1] - 2.0
    assert np.all(log.x[tail, E] > rig.e_min + 0.3) and np.max(np.abs(log.x[tail, EDOT])) < 0.03   # hovers


@pytest.mark.parametrize("mode", ["lqr_i", "lqr"])
def test_full_right_stick_keeps_the_travel_rate_within_its_soft_limit(rig, mode):
    log, _ = fly(rig, mode, "full_right")
    lamdot = np.abs(log.x[:, LAMDOT])
    assert np.max(lamdot) <= rig.travel_rate + 0.05
    assert np.max(lamdot) > 0.8 * rig.travel_rate                     # the stick did push it there
    # the same stick on a rig with room to spare: the travel spins far past that limit
    free, _ = fly(dataclasses.replace(rig, travel_rate=10.0), mode, "full_right")
    assert np.max(np.abs(free.x[:, LAMDOT])) > 1.5 * rig.travel_rate
