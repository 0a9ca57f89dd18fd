"""Parameters, model, encoders and simulator against the report's equations."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from plant.encoders import angles_to_counts, counts_to_angles
from plant.model import (augmented_model, dynamics, equilibrium, linearise, numerical_jacobian,
                         part3_model, part4_model)
from plant.params import HeliParams, RigFileError, load_rig, params_from_dict
from plant.sim.simulator import SimConfig, Simulator

OTHER_RIGS = [HeliParams(), HeliParams(v_s_star=6.5, m_c=1.87), HeliParams(v_s_star=7.74, l_h=0.65)]


def test_derived_constants_follow_table_1(rig):
    g = 9.81
    l2 = 0.46 * 1.92 * g - 2 * 0.66 * 0.72 * g
    kf = -l2 / (6.88 * 0.66)
    assert kf == pytest.approx(0.145, abs=5e-4)          # eq. (19) as the report prints it
    assert rig.k_f == pytest.approx(kf)
    assert rig.k1 == pytest.approx(0.175 * kf / (2 * 0.72 * 0.175**2))
    jlam = 1.92 * 0.46**2 + 2 * 0.72 * (0.66**2 + 0.175**2)
    assert rig.k3 == pytest.approx(-0.66 * kf * 6.88 / jlam)
    assert rig.k3 == pytest.approx(-0.61, abs=0.01)      # LAB.md: the report's -0.0889 drops V_s*
    assert rig.e_off == pytest.approx(0.5149, abs=1e-4)


def test_rig_file_round_trip_and_errors(tmp_path):
    p = tmp_path / "rig7.toml"
    p.write_text('name = "rig7"\n[calibration]\nv_s_star = 7.1\ne_off_deg = 30.0\n')
    prm = load_rig(p)
    assert (prm.name, prm.v_s_star) == ("rig7", 7.1)
    assert prm.e_off == pytest.approx(math.radians(30.0))
    with pytest.raises(RigFileError, match="v_s_star"):
        params_from_dict({"calibration": {"v_s_star": -1.0}})
    with pytest.raises(RigFileError, match="unknown"):
        params_from_dict({"calibraton": {}})
    with pytest.raises(RigFileError, match="not found"):
        load_rig(tmp_path / "missing.toml")
    with pytest.raises(RigFileError, match="heavier"):
        params_from_dict({"mass": {"m_c": 5.0}})


@pytest.mark.parametrize("prm", OTHER_RIGS)
def test_equilibrium_has_zero_acceleration(prm):
    x0, u0 = equilibrium(prm)
    np.testing.assert_allclose(dynamics(x0, u0, prm), 0.0, atol=1e-12)
    assert u0.sum() == pytest.approx(prm.v_s_star)


@pytest.mark.parametrize("prm", OTHER_RIGS)
def test_analytic_jacobian_matches_finite_differences(prm):
    A, B = linearise(prm)
    An, Bn = numerical_jacobian(prm)
    np.testing.assert_allclose(A, An, atol=1e-7)
    np.testing.assert_allclose(B, Bn, atol=1e-7)


def test_reduced_models_are_slices_of_the_full_one(rig):
    A, B, C = part3_model(rig)
    np.testing.assert_allclose(B, [[0, 0], [0, rig.k1], [rig.k2, 0]])
    assert np.linalg.matrix_rank(np.hstack([B, A @ B, A @ A @ B])) == 3   # eq. (39)
    Abar, Bbar, _ = augmented_model(rig)
    np.testing.assert_allclose(Abar[3:, :3], C)
    assert Abar.shape == (5, 5) and Bbar.shape == (5, 2)
    A6, _, C6 = part4_model(rig, "elev_travel")
    assert C6.shape == (2, 6) and A6[5, 0] == pytest.approx(rig.k3)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_ideal_simulator_agrees_with_linear_model_for_small_deviations(rig, integrator):
    dt = 0.002
    x0 = np.array([0.01, 0.0, 0.005, 0.0, 0.0, 0.0])
    sim = Simulator(rig, dt, SimConfig.ideal(integrator=integrator), x0=x0)
    A, B = linearise(rig)
    _, u0 = equilibrium(rig)
    du = np.array([0.05, 0.02])           # [Vs~, Vd~]
    volts = u0 + np.array([(du[0] + du[1]) / 2, (du[0] - du[1]) / 2])
    n = 500
    M = expm(np.block([[A, B], [np.zeros((2, 8))]]) * dt * n)
    x_lin = M[:6, :6] @ x0 + M[:6, 6:] @ du
    for _ in range(n):
        sim.step(volts)
    err = np.abs(sim.state - x_lin)
    assert err.max() < 2e-4, err          # second order in deviations of 1e-2
    assert np.abs(sim.state - x0).max() > 1e-3   # and it did move


def test_rk4_is_far_more_accurate_than_euler(rig):
    x0 = np.array([0.2, 0.0, 0.1, 0.0, 0.0, 0.0])
    u = np.array([3.6, 3.3])
    ref = Simulator(rig, 0.0001, SimConfig.ideal(), x0=x0)
    for _ in range(20000):
        ref.step(u)
    errs = {}
    for integ in ("rk4", "euler"):
        s = Simulator(rig, 0.002, SimConfig.ideal(integrator=integ), x0=x0)
        for _ in range(1000):
            s.step(u)
        errs[integ] = np.abs(s.state - ref.state).max()
    assert errs["rk4"] < errs["euler"] / 100


def test_simulator_is_deterministic_for_a_seed(rig):
    cfg = SimConfig(noise_std=(1e-3, 1e-3, 1e-3), seed=7)
    runs = []
    for seed in (7, 7, 8):
        s = Simulator(rig, 0.002, dataclasses.replace(cfg, seed=seed))
        ys = []
        for _ in range(200):
            s.step([3.5, 3.4])
            ys.append(s.measure())
        runs.append(np.array(ys))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@pytest.mark.parametrize("counts", [(0, 0, 0), (8191, -2047, -300), (-5, 17, -720), (123456, 33, 0)])
def test_encoder_counts_round_trip_exactly(rig, counts):
    np.testing.assert_array_equal(angles_to_counts(counts_to_angles(counts, rig), rig), counts)


def test_quantised_measurement_is_what_the_encoders_read(rig):
    sim = Simulator(rig, 0.002, SimConfig(), x0=np.array([0.1234, 0, -0.2345, 0, 1.3456, 0]))
    y = sim.measure()
    np.testing.assert_allclose(y, counts_to_angles(angles_to_counts(sim.state[[0, 2, 4]], rig), rig))
    res = np.array([2 * np.pi / 4096, 2 * np.pi / 4096, 2 * np.pi / 8192])
    assert np.all(np.abs(y - sim.state[[0, 2, 4]]) <= res / 2 + 1e-12)
    np.testing.assert_allclose(sim.measurement_variance(), res**2 / 12)


def test_mechanical_stops_hold_the_arm(rig):
    sim = Simulator(rig, 0.002, SimConfig())    # from the table, motors off
    for _ in range(500):
        sim.step([0.0, 0.0])
    assert sim.state[2] == pytest.approx(rig.e_min)
    assert sim.state[3] == 0.0
    for _ in range(3000):                       # full power: up to the top stop
        sim.step([5.0, 5.0])
    assert sim.state[2] == pytest.approx(rig.e_max)
    for _ in range(2000):                       # full pitch: against the pitch stop
        sim.step([5.0, -5.0])
    assert sim.state[0] == pytest.approx(rig.pitch_limit)


def test_saturation_and_motor_lag(rig):
    sim = Simulator(rig, 0.002, SimConfig(motor_tau=0.05))
    sim.step([20.0, -20.0])
    mf, mb = sim.motor_volts
    expected = 5.0 * (1 - math.exp(-0.002 / 0.05))     # saturated at 5 V, then lagged exactly
    assert mf == pytest.approx(expected) and mb == pytest.approx(-expected)


def test_imbalance_makes_pitch_drift_with_zero_vd(rig):
    x0 = np.zeros(6)
    drift = {}
    for bias in (0.0, 1.5e-3):
        s = Simulator(rig, 0.002, SimConfig.ideal(pitch_bias=bias), x0=x0)
        for _ in range(250):
            s.step([rig.v_s_star / 2] * 2)
        drift[bias] = s.state[0]
    assert drift[0.0] == pytest.approx(0.0, abs=1e-12)
    assert drift[1.5e-3] < -1e-3     # front heavier: the nose goes down, as the report saw


def test_cubic_thrust_keeps_the_hover_point(rig):
    s = Simulator(rig, 0.002, SimConfig.ideal(cubic_thrust=0.3), x0=np.zeros(6))
    for _ in range(500):
        s.step([rig.v_s_star / 2] * 2)
    np.testing.assert_allclose(s.state, 0.0, atol=1e-9)


def test_batch_simulator_matches_the_scalar_one(rig):
    from plant.sim.batch import BatchSimulator

    cfg = SimConfig.ideal(friction=(2e-3, 1e-2, 2e-2), pitch_bias=1.5e-3)
    X0 = np.array([[0.1, 0, 0.05, 0, 0, 0], [-0.2, 0.1, -0.1, 0.05, 1.0, 0.3]])
    U = np.array([[3.6, 3.3], [3.2, 3.5]])
    batch = BatchSimulator(rig, 0.002, cfg)
    X = X0.copy()
    for _ in range(300):
        X = batch.step(X, U)
    for i in range(2):
        s = Simulator(rig, 0.002, cfg, x0=X0[i])
        for _ in range(300):
            s.step(U[i])
        np.testing.assert_allclose(X[i], s.state, rtol=1e-12, atol=1e-12)
