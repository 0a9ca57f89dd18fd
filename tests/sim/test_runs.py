"""Closed loops on the nonlinear simulator: each controller tracks, observers converge, safety holds."""

import dataclasses
import functools
import math

import numpy as np
import pytest

from backend.sim.runs import run, scenario_metrics
from backend.control.config import LabConfig
from backend.control.designs import design_lab
from backend.control.faults import F_NON_FINITE, F_SATURATED
from backend.control.pipeline import Pipeline
from backend.sim.scenarios import SCENARIOS, STEP_TIME
from plant.io.sim_plant import SimPlant
from plant.sim.simulator import SimConfig

# one design per rig and configuration for the module (tests fly the same ones in several scenarios)
designed = functools.lru_cache(maxsize=None)(design_lab)

IDEAL = SimConfig.ideal()


@pytest.fixture(scope="module")
def free_travel(rig):
    """The rig with room for the travel: a pitch held at 0.2 rad spins the travel past the
    rig's soft limit (1 rad/s) within seconds, and the governor would then take the pitch
    reference back; the pitch-loop tests below measure the loop, not the governor."""
    return dataclasses.replace(rig, travel_rate=10.0)


def fly(rig, patch, scenario, sim=IDEAL, plant_params=None, duration=None):
    sc = SCENARIOS[scenario]
    cfg = LabConfig().updated(patch).updated({k: v for k, v in sc.overrides.items() if k == patch["mode"]})
    log = run(designed(rig, cfg), sc, sim, duration, plant_params)
    return log, scenario_metrics(log, sc)


@pytest.mark.parametrize("kpd", [3.9751, 2.0, 1.0])
def test_pd_pitch_overshoot_follows_its_damping(free_travel, kpd):
    rig = free_travel
    kpp = 4.0
    w0 = math.sqrt(rig.k1 * kpp)
    zeta = rig.k1 * kpd / (2 * w0)
    expected = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    settle = 4 / (zeta * w0)    # 2 % settling time of the ideal second-order loop
    _, m = fly(rig, {"mode": "pd", "estimator": "full", "pd": {"kpp": kpp, "kpd": kpd}}, "pitch_step",
               duration=STEP_TIME + 2.5 * settle)
    assert m["p"].overshoot == pytest.approx(expected, abs=1.5 + 0.05 * expected)
    assert abs(m["p"].steady_state_error) < 2e-3


@pytest.mark.parametrize("krp", [-1.2, -0.6])
def test_travel_rate_is_first_order_with_pole_k3_krp(rig, krp):
    pole = rig.k3 * krp          # 1/s: the closed loop's pole is at -K3 K_rp
    fast_pitch = {"kpp": 60.0, "kpd": 2 * 0.9 * math.sqrt(rig.k1 * 60.0) / rig.k1, "krp": krp}
    log, m = fly(rig, {"mode": "pd", "estimator": "full", "pd": fast_pitch}, "travel_rate_step",
                 duration=STEP_TIME + 6 / pole)
    k_tau = np.searchsorted(log.t, STEP_TIME + 1 / pole)
    reached = log.x[k_tau, 5] / 0.3
    assert reached == pytest.approx(1 - math.exp(-1), abs=0.06)   # 63 % at one time constant
    assert m["lamdot"].overshoot < 2.0
    assert abs(m["lamdot"].steady_state_error) < 0.01


@pytest.mark.parametrize("mode,scenario,signal,step,duration,tolerance", [
    ("lqr", "pitch_step", "p", 0.2, 12.0, 0.1),
    ("lqr_i", "pitch_step", "p", 0.2, 12.0, 0.03),
    ("lqr", "elev_rate_step", "edot", 0.1, 4.0, 0.1),
    ("lqr_i", "elev_rate_step", "edot", 0.1, 4.0, 0.1),
])
def test_lqr_tracks_its_references(free_travel, mode, scenario, signal, step, duration, tolerance):
    """LQR's P is exact for the linear model only: gravity's torque changes as e climbs."""
    rig = free_travel
    _, m = fly(rig, {"mode": mode, "estimator": "full"}, scenario, duration=duration)
    assert m[signal].rise_time < 3.0
    assert abs(m[signal].steady_state_error) < tolerance * step


def test_integral_action_removes_the_error_lqr_leaves(free_travel):
    """10 % less thrust per volt than designed for, plus the pitch imbalance.

    The filtered derivative keeps the rates unbiased; an observer's model lacks friction.
    """
    rig = free_travel
    weak = dataclasses.replace(rig, v_s_star=rig.v_s_star / 0.9)   # K_f is 10 % lower
    assert weak.k_f == pytest.approx(0.9 * rig.k_f)
    real = SimConfig()
    errs = {}
    for mode in ("lqr", "lqr_i"):
        log, m = fly(rig, {"mode": mode, "estimator": "derivative"}, "pitch_step", real, weak,
                     duration=15.0)
        tail = slice(int(0.8 * len(log.t)), None)
        errs[mode] = (abs(m["p"].steady_state_error), abs(np.mean(log.x[tail, 3])))
    assert errs["lqr"][0] > 0.01 and errs["lqr"][1] > 0.01       # pitch and edot off
    assert errs["lqr_i"][0] < 0.1 * errs["lqr"][0]
    assert errs["lqr_i"][1] < 0.1 * errs["lqr"][1]


@pytest.mark.parametrize("estimator", ["full", "kalman"])
def test_observer_converges_faster_than_the_controller_to_the_noise_floor(rig, estimator):
    sim = SimConfig(noise_std=(5e-4, 5e-4, 5e-4), seed=3)
    cfg = LabConfig().updated({"mode": "lqr", "estimator": estimator})
    d = design_lab(rig, cfg, measurement_var=np.full(3, 5e-4**2) + (2 * np.pi / 4096) ** 2 / 12)
    plant = SimPlant(rig, d.dt, sim)
    plant.sim.reset(np.zeros(6), motors=(rig.v_s_star / 2,) * 2)
    pipe = Pipeline(d)
    pipe.arm()
    pipe.estimator.reset(np.array([0.05, 0.3, -0.05, 0.2, 0.05, -0.2]))   # wrong start
    r = np.zeros(6)
    errs = []
    for _ in range(int(3.0 / d.dt)):
        y = plant.read()
        out = pipe.tick(y, r)
        errs.append(out.xhat - plant.sim.state)
        plant.write(out.volts)
    errs = np.abs(np.array(errs))
    slowest_ctrl = 1 / np.min(np.abs(d.lqr.poles.real))     # s
    k = int(slowest_ctrl / d.dt)
    assert np.all(errs[k:, [0, 2, 4]].max(axis=0) < 6e-3)   # angles: a few noise sigmas
    assert np.all(errs[k:, [1, 3, 5]].max(axis=0) < 0.15)    # rates
    assert errs[-500:, [0, 2, 4]].std() < 2e-3


def test_nan_measurement_gives_zero_volts_and_a_latched_fault(rig):
    d = design_lab(rig, LabConfig().updated({"mode": "lqr_i", "estimator": "full"}))
    pipe = Pipeline(d)
    pipe.arm()
    r = np.zeros(6)
    y = np.zeros(3)
    for _ in range(10):
        good = pipe.tick(y, r)
    assert np.any(np.asarray(good.volts) != 0)
    bad = pipe.tick(np.array([np.nan, 0.0, 0.0]), r)
    np.testing.assert_array_equal(bad.volts, 0.0)
    assert bad.flags & F_NON_FINITE and np.all(np.isfinite(bad.xhat))
    again = pipe.tick(y, r)                    # good data again: still off until armed
    np.testing.assert_array_equal(again.volts, 0.0)
    assert again.flags & F_NON_FINITE
    pipe.arm()
    assert np.any(np.asarray(pipe.tick(y, r).volts) != 0)


def test_motor_commands_never_exceed_the_limit(rig):
    d = design_lab(rig, LabConfig().updated({"mode": "lqr", "estimator": "derivative"}))
    pipe = Pipeline(d)
    pipe.arm()
    r = np.array([50.0, 50.0, 0, 0, 0, 0])     # absurd reference
    out = pipe.tick(np.zeros(3), r)
    assert np.max(np.abs(out.volts)) == pytest.approx(rig.v_max)
    assert out.flags & F_SATURATED


def test_retuning_lqr_i_in_flight_is_bumpless(rig):
    cfg = LabConfig().updated({"mode": "lqr_i", "estimator": "full"})
    d = design_lab(rig, cfg)
    plant = SimPlant(rig, d.dt, SimConfig())
    plant.sim.reset(np.zeros(6), motors=(rig.v_s_star / 2,) * 2)
    pipe = Pipeline(d)
    pipe.arm()
    r = np.array([0.1, 0.05, 0, 0, 0, 0])
    for _ in range(1000):
        out = pipe.tick(plant.read(), r)
        plant.write(out.volts)
    before = np.asarray(out.volts)
    pipe.swap(design_lab(rig, cfg.updated({"lqr_i": {"q": [40, 10, 100, 40, 100]}})), r)
    after = np.asarray(pipe.tick(plant.read(), r).volts)
    assert np.max(np.abs(after - before)) < 0.05


def test_gain_sweep_flies_each_design_like_the_single_loop(rig):
    """Every gain set of a batched sweep settles to its reference like the design says."""
    from backend.control.synthesis import lqr, reference_gain
    from backend.sim.sweep import sweep_lqr
    from plant.model import part3_model

    A, B, C = part3_model(rig)
    Ks, Ps = [], []
    for scale in (0.5, 1.0, 4.0):
        K, _, _ = lqr(A, B, np.array([20.0, 10.0, 50.0]) * scale, [0.1, 1.0])
        Ks.append(K)
        Ps.append(reference_gain(A, B, K, C))
    X = sweep_lqr(rig, np.array(Ks), np.array(Ps), np.array([0.1, 0.0]), 8.0, 0.002)
    np.testing.assert_allclose(X[-1, :, 0], 0.1, atol=2e-3)          # p -> p_c
    # edot -> 0 but for the lift cos(p) loses, which LQR without integral action leaves
    np.testing.assert_allclose(X[-1, :, 3], 0.0, atol=5e-3)
    t90 = [np.argmax(X[:, i, 0] >= 0.09) for i in range(3)]
    assert t90[0] > t90[1] > t90[2]       # heavier Q: faster
