"""Scripted take-off and landing, pure: time and the estimate are handed in tick by tick."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.control.manoeuvres import ManoeuvreConfig, ManoeuvreError, Manoeuvres, trapezoid
from backend.control.safety import MAX_EDOT_C
from backend.control.signals import R_EC, R_EDOTC, R_PC
from plant.signals import E

DT = 0.002
CFG = ManoeuvreConfig()


def at(e: float) -> np.ndarray:
    x = np.zeros(6)
    x[E] = e
    return x


@settings(max_examples=100, deadline=None)
@given(distance=st.floats(0.001, 1.5), v=st.floats(0.02, 0.5), a=st.floats(0.02, 1.0))
def test_trapezoid_moves_rest_to_rest_within_its_rate(distance, v, a):
    ts = np.linspace(-0.5, distance / v + v / a + 1.0, 3000)
    pos, vel = np.array([trapezoid(t, distance, v, a) for t in ts]).T
    assert pos[0] == 0 and vel[0] == 0 and pos[-1] == pytest.approx(distance) and vel[-1] == 0
    assert np.all(np.diff(pos) >= -1e-12)                    # never goes back
    assert np.all(vel <= v * (1 + 1e-9)) and np.all(vel >= 0)
    # the rate is the position's derivative (trapezoidal rule over each interval)
    np.testing.assert_allclose(np.diff(pos), 0.5 * (vel[1:] + vel[:-1]) * np.diff(ts),
                               atol=a * np.diff(ts).max() ** 2)


def test_refused_when_not_armed_or_without_an_elevation_loop(rig):
    m = Manoeuvres(rig)
    with pytest.raises(ManoeuvreError, match="armed"):
        m.command("takeoff", 0.0, at(rig.e_min), "lqr_i", armed=False)
    with pytest.raises(ManoeuvreError, match="elevation loop"):
        m.command("land", 0.0, at(0.0), "feedforward", armed=True)
    with pytest.raises(ValueError, match="unknown"):
        m.command("loop_the_loop", 0.0, at(0.0), "lqr_i", armed=True)
    assert m.name == ""


def fly(m, mode, e0, t_end, e_of_t=None, r_op=None, armed=True):
    """Run ``m`` from t = 0 with the arm at ``e_of_t(t)`` (default: following the reference)."""
    steps, e = [], e0
    for k in range(int(t_end / DT)):
        t = k * DT
        if e_of_t is not None:
            e = e_of_t(t)
        step = m.reference(t, np.zeros(6) if r_op is None else r_op(t), at(e), mode, armed)
        steps.append((t, e, step))
        if e_of_t is None:            # a perfect elevation loop: the arm is where it is asked
            e = step.r[R_EC] if mode == "pd" else e + DT * step.r[R_EDOTC]
    return steps


@pytest.mark.parametrize("mode", ["pd", "lqr", "lqr_i"])
def test_takeoff_climbs_gently_from_the_table_to_hover_and_hands_back(rig, mode):
    m = Manoeuvres(rig)
    ev = m.command("takeoff", 0.0, at(rig.e_min), mode, armed=True)
    assert ev == {"event": "manoeuvre", "name": "takeoff", "state": "started"} and m.name == "takeoff"
    steps = fly(m, mode, rig.e_min, 12.0)
    done = [(t, s) for t, _, s in steps if s.events]
    assert len(done) == 1 and done[0][1].events[0]["state"] == "done" and not done[0][1].disarm
    t_done = done[0][0]
    assert abs(rig.e_min) / CFG.climb_rate < t_done < abs(rig.e_min) / CFG.climb_rate + 4.0
    flying = [s.r for t, _, s in steps if t < t_done]
    assert all(r[R_PC] == 0 for r in flying)
    if mode == "pd":
        ecs = np.array([r[R_EC] for r in flying])
        assert ecs[0] == pytest.approx(rig.e_min, abs=1e-6) and ecs[-1] == pytest.approx(0.0, abs=1e-9)
        assert np.max(np.diff(ecs)) <= CFG.climb_rate * DT * (1 + 1e-9)
    else:
        edots = np.array([r[R_EDOTC] for r in flying])
        # climbs throughout (but for round-off-sized corrections) and never faster than asked
        assert np.all(edots >= -1e-4) and np.max(edots) <= 1.01 * CFG.climb_rate
    assert m.name == "" and abs(steps[-1][1]) < CFG.hover_tol
    np.testing.assert_array_equal(steps[-1][2].r, 0.0)          # the operator's centred reference


@pytest.mark.parametrize("mode", ["pd", "lqr_i"])
def test_land_descends_to_the_table_and_disarms_once_it_rests(rig, mode):
    m = Manoeuvres(rig)
    m.command("land", 0.0, at(0.0), mode, armed=True)
    table = rig.e_min

    def arm_e(t):                     # follows the profile down and then rests on the table
        return max(table, -CFG.descent_rate * max(t - 1.0, 0.0))

    steps = fly(m, mode, 0.0, 15.0, e_of_t=arm_e)
    disarms = [(t, s) for t, _, s in steps if s.disarm]
    assert len(disarms) == 1
    t_off, step = disarms[0]
    assert step.events == [{"event": "manoeuvre", "name": "land", "state": "done", "disarmed": True}]
    t_rest = next(t for t, e, _ in steps if e - table < CFG.rest_band)
    assert t_off == pytest.approx(t_rest + CFG.rest_s, abs=2 * DT)
    before = [s.r for t, _, s in steps if t < t_off]
    if mode == "pd":
        assert min(r[R_EC] for r in before) >= table - CFG.press - 1e-9
    else:
        assert all(-MAX_EDOT_C <= r[R_EDOTC] <= 0.0 + 1e-9 for r in before[int(1.0 / DT):])
    assert m.name == ""


def test_the_deadman_keeps_a_landing_landing_and_the_stick_cancels_it(rig):
    m = Manoeuvres(rig)
    m.command("land", 0.0, at(0.0), "lqr_i", armed=True)
    quiet = fly(m, "lqr_i", 0.0, 2.0)                 # nobody heard: the centred reference
    assert m.name == "land" and all(not s.events for _, _, s in quiet)
    stick = np.zeros(6)
    stick[R_PC] = 0.2
    step = m.reference(2.0, stick, at(-0.1), "lqr_i", True)
    assert step.events == [{"event": "manoeuvre", "name": "land", "state": "cancelled", "by": "operator"}]
    np.testing.assert_array_equal(step.r, stick)
    assert m.name == ""


@pytest.mark.parametrize("armed,mode,why", [(False, "lqr_i", "disarmed"), (True, "feedforward", "mode")])
def test_a_disarm_or_a_switch_to_feedforward_cancels(rig, armed, mode, why):
    m = Manoeuvres(rig)
    m.command("takeoff", 0.0, at(rig.e_min), "lqr_i", armed=True)
    step = m.reference(1.0, np.zeros(6), at(rig.e_min), mode, armed)
    assert step.events[0]["by"] == why and m.name == "" and not step.disarm


def test_cancel_and_replace(rig):
    m = Manoeuvres(rig)
    m.command("takeoff", 0.0, at(rig.e_min), "lqr", armed=True)
    m.command("land", 1.0, at(rig.e_min + 0.05), "lqr", armed=True)    # a landing replaces it
    assert m.name == "land"
    assert m.command("cancel", 2.0, at(0.0), "lqr", armed=True)["name"] == "land"
    assert m.name == "" and m.command("cancel", 3.0, at(0.0), "lqr", armed=False)["name"] == ""
    r = np.full(6, 0.0)
    assert m.reference(4.0, r, at(0.0), "lqr", True).r is r             # none running: untouched


def test_landing_from_the_table_disarms_after_the_rest_time(rig):
    m = Manoeuvres(rig)
    m.command("land", 10.0, at(rig.e_min), "lqr_i", armed=True)
    steps = [m.reference(10.0 + k * DT, np.zeros(6), at(rig.e_min), "lqr_i", True) for k in range(400)]
    first = next(k for k, s in enumerate(steps) if s.disarm)
    assert first * DT == pytest.approx(CFG.rest_s, abs=DT) and sum(s.disarm for s in steps) == 1
    edots = [s.r[R_EDOTC] for s in steps[:first]]
    assert all(v <= 0.0 for v in edots) and edots[-1] < 0      # presses on the table until it disarms
