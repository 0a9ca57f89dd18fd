"""The table logic and the travel-rate soft limit, pure: no simulator, measurements fed by hand."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.control.config import LabConfig
from backend.control.controllers import LQRI, PDTravel
from backend.control.designs import design_lab
from backend.control.pipeline import (EC_RATE, LIFT_BAND, REST_EDOT, TABLE_BAND, TAKEOFF_S, Pipeline,
                                      TableLogic)
from backend.control.safety import GOVERNOR_BAND, TRAVEL_LEAD_S, SoftLimits, govern_travel, limit_reference
from backend.control.signals import R_EC, R_EDOTC, R_LAMDOTC, R_PC, R_VD
from plant.params import RigFileError, params_from_dict
from plant.signals import LAMDOT, Y_E

MODES = ("feedforward", "pd", "lqr", "lqr_i")


@pytest.fixture(scope="module")
def designs(rig):
    return {m: design_lab(rig, LabConfig().updated({"mode": m})) for m in MODES}


def table_y(rig, lift=0.0):
    """Measured [p, e, lam] with the head on the table (or ``lift`` rad above it)."""
    y = np.zeros(3)
    y[Y_E] = rig.e_min + lift
    return y


def operator_reference():
    """Everything an operator could hold over while the rig sits on the table."""
    r = np.zeros(6)
    r[R_PC], r[R_LAMDOTC], r[R_VD], r[R_EC] = 0.4, 0.8, 2.0, 0.0
    return r


@pytest.mark.parametrize("mode", MODES)
def test_on_the_table_nothing_winds_up_pitches_or_creeps(rig, designs, mode):
    """Five seconds armed on the table with the stick held over: no pitch command, no wind-up."""
    pipe = Pipeline(designs[mode])
    pipe.arm()
    y, r = table_y(rig), operator_reference()
    for _ in range(int(5.0 / pipe.design.dt)):
        out = pipe.tick(y, r)
        vf, vb = out.volts
        assert vf - vb == pytest.approx(0.0, abs=1e-9)          # V_d = 0: level pitch is held
        assert out.r[R_PC] == 0 and out.r[R_LAMDOTC] == 0 and out.r[R_VD] == 0
    assert pipe.table.on_table and pipe.table.authority == 0.0 and pipe.table.active() == ["table"]
    ctrl = pipe.controller
    if isinstance(ctrl, LQRI):
        np.testing.assert_array_equal(ctrl.xa, 0.0)               # gamma and zeta held
    if isinstance(ctrl, PDTravel):
        assert ctrl.integral == 0.0                               # elevation integrator held
    if mode in ("lqr", "lqr_i"):
        # a centred elevation stick waits on the table: less lift than the table's hover needs
        assert out.r[R_EDOTC] == pytest.approx(-REST_EDOT)
        assert vf + vb < rig.v_s_star * math.cos(rig.e_min)


@pytest.mark.parametrize("mode", ["pd", "lqr", "lqr_i"])
def test_after_lift_off_the_pitch_authority_ramps_and_the_integrators_resume(rig, designs, mode):
    pipe = Pipeline(designs[mode])
    pipe.arm()
    r, dt = operator_reference(), designs[mode].dt      # (and a steady elevation: no motor saturates)
    pcs = []
    lifts = np.linspace(0.0, LIFT_BAND + 0.02, int(1.0 / dt))       # climbs off in a second ...
    lifts = np.concatenate([lifts, np.full(int((TAKEOFF_S + 0.5) / dt), lifts[-1])])   # ... and hovers
    said = set()
    for lift in lifts:
        out = pipe.tick(table_y(rig, lift), r)
        pcs.append(out.r[R_PC])
        said.update(pipe.table.active())
    pcs = np.array(pcs)
    assert said == {"table", "takeoff"} and pipe.table.active() == []
    assert np.max(np.abs(np.diff(pcs))) <= r[R_PC] * dt / TAKEOFF_S + 1e-12     # a ramp, no step
    assert pcs[-1] == pytest.approx(r[R_PC]) and pipe.table.authority == 1.0
    ctrl = pipe.controller
    if isinstance(ctrl, LQRI):
        assert np.all(ctrl.xa != 0.0)
    if isinstance(ctrl, PDTravel):
        assert ctrl.integral != 0.0


def test_the_table_band_has_hysteresis(rig):
    logic = TableLogic(rig, 0.002)
    mid = rig.e_min + 0.5 * (TABLE_BAND + LIFT_BAND)
    assert logic.update(rig.e_min) == 0.0 and logic.on_table
    logic.update(mid)
    assert logic.on_table                                # between the bands: still on the table
    logic.update(rig.e_min + LIFT_BAND + 1e-3)
    assert not logic.on_table
    logic.update(mid)
    assert not logic.on_table                            # and still flying
    logic.update(rig.e_min + TABLE_BAND)
    assert logic.on_table and logic.authority == 0.0


def test_arming_in_the_air_gives_full_authority_at_once(rig):
    logic = TableLogic(rig, 0.002)
    assert logic.update(0.0) == 1.0 and not logic.on_table


def test_pd_elevation_reference_climbs_at_its_rate_from_where_the_arm_is(rig, designs):
    pipe = Pipeline(designs["pd"])
    pipe.arm()
    r, dt = np.zeros(6), designs["pd"].dt          # centred stick: PD's hover, e_c = 0
    ecs = [pipe.tick(table_y(rig), r).r[R_EC] for _ in range(int(1.0 / dt))]
    assert ecs[0] == pytest.approx(rig.e_min + EC_RATE * dt)
    np.testing.assert_allclose(np.diff(ecs), EC_RATE * dt, rtol=1e-9)


def test_switching_to_pd_on_the_table_is_bumpless(rig, designs):
    pipe = Pipeline(designs["lqr_i"])
    pipe.arm()
    y, r = table_y(rig), np.zeros(6)
    r[R_EDOTC] = 0.1
    for _ in range(200):
        before = pipe.tick(y, r)
    pipe.swap(designs["pd"], before.r)
    after = pipe.tick(y, np.zeros(6))
    assert np.max(np.abs(np.subtract(after.volts, before.volts))) < 0.05


def test_rig_file_travel_rate_is_read_and_checked(rig):
    prm = params_from_dict({"limits": {"travel_rate": 0.7}})
    assert prm.travel_rate == 0.7 and SoftLimits.of(prm).lamdot == 0.7
    r = limit_reference(np.array([0, 0, 0, 5.0, 0, 0]), SoftLimits.of(prm), e_now=0.0)
    assert r[R_LAMDOTC] == pytest.approx(0.7)
    for bad in (0.0, -1.0, math.inf, math.nan, "fast"):
        with pytest.raises(RigFileError):
            params_from_dict({"limits": {"travel_rate": bad}})


def test_governor_lets_a_slowing_pitch_through_and_stops_a_speeding_one(rig):
    lim = SoftLimits.of(rig)
    speeding = 0.3 * math.copysign(1.0, -lim.k3)        # K3 p_c < 0: drives lamdot negative
    assert govern_travel(speeding, lim, -0.5 * lim.lamdot) == speeding
    assert govern_travel(speeding, lim, -lim.lamdot) == 0.0
    assert govern_travel(speeding, lim, -1.5 * lim.lamdot) == 0.0
    assert govern_travel(-speeding, lim, -1.5 * lim.lamdot) == -speeding     # slows it: allowed
    assert govern_travel(speeding, lim, +1.5 * lim.lamdot) == speeding       # slows it: allowed
    halfway = -(1 - GOVERNOR_BAND / 2) * lim.lamdot
    assert govern_travel(speeding, lim, halfway) == pytest.approx(speeding / 2)
    # a pitch already tilted counts as the rate it will add while the loop levels it
    ahead = 0.5 * lim.lamdot / (abs(lim.k3) * TRAVEL_LEAD_S)
    assert govern_travel(speeding, lim, -0.5 * lim.lamdot, p_now=math.copysign(ahead, speeding)) == 0.0


def test_the_table_logic_says_when_the_governor_holds_the_pitch_back(rig):
    logic, x, r = TableLogic(rig, 0.002), np.zeros(6), np.zeros(6)
    r[R_PC] = 0.3 * math.copysign(1.0, -rig.k3)          # speeds lamdot up in the negative sense
    out, _ = logic.shape("lqr", x, r)
    assert out[R_PC] == r[R_PC] and logic.active() == []
    x[LAMDOT] = -rig.travel_rate
    out, _ = logic.shape("lqr", x, r)
    assert out[R_PC] == 0.0 and logic.active() == ["travel_rate"]


@settings(max_examples=200, deadline=None)
@given(p_c=st.floats(-0.5, 0.5), lamdot=st.floats(-3.0, 3.0), p_now=st.floats(-0.5, 0.5))
def test_governed_pitch_never_grows_and_never_flips(rig, p_c, lamdot, p_now):
    out = govern_travel(p_c, SoftLimits.of(rig), lamdot, p_now)
    assert abs(out) <= abs(p_c) and out * p_c >= 0


def test_governor_is_continuous_in_the_travel_rate(rig):
    lim = SoftLimits.of(rig)
    rates = np.linspace(-2 * lim.lamdot, 2 * lim.lamdot, 4001)
    out = np.array([govern_travel(0.3, lim, w) for w in rates])
    slope = 0.3 / (GOVERNOR_BAND * lim.lamdot)
    assert np.max(np.abs(np.diff(out))) <= slope * (rates[1] - rates[0]) * (1 + 1e-9)


def test_on_table_logic_uses_the_rig_files_table(rig):
    high = dataclasses.replace(rig, e_off=math.radians(20.0))
    logic = TableLogic(high, 0.002)
    assert logic.update(high.e_min + 0.5 * TABLE_BAND) == 0.0
    assert TableLogic(high, 0.002).update(rig.e_min) == 0.0           # below: on the table too
    assert TableLogic(rig, 0.002).update(high.e_min) == 1.0           # 9.5 deg up: flying
