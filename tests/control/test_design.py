"""Designs: poles are what was asked, gains are right, and every bad input gets its own error."""

import control
import numpy as np
import pytest

from backend.control.config import ConfigError, LabConfig
from backend.control.synthesis import (DesignError, appendix_c_poles, lqr, place, place_observer,
                            reference_gain)
from backend.control.designs import design_lab
from backend.control.report import report_comparison
from plant.model import output_matrix, part3_model, part4_model


def sorted_c(p):
    return np.sort_complex(np.asarray(p, dtype=complex))


@pytest.fixture(scope="module")
def design(rig, lab_config):
    return design_lab(rig, lab_config)


def test_lqr_matches_python_control_and_is_stable(rig, lab_config):
    A, B, _ = part3_model(rig)
    K, S, poles = lqr(A, B, lab_config.lqr.q, lab_config.lqr.r)
    K_ref, S_ref, E_ref = control.lqr(A, B, np.diag(lab_config.lqr.q), np.diag(lab_config.lqr.r))
    np.testing.assert_allclose(K, K_ref, rtol=1e-9)
    np.testing.assert_allclose(sorted_c(np.linalg.eigvals(A - B @ K)), sorted_c(E_ref), rtol=1e-9)
    assert np.all(poles.real < 0)


@pytest.mark.parametrize("which", ["lqr", "lqr_i"])
def test_reference_gain_gives_unit_dc_gain(rig, design, which):
    A, B, C = part3_model(rig)
    fb = getattr(design, which)
    K = fb.K[:, :3]
    dc = C @ np.linalg.solve(B @ K - A, B) @ fb.P
    np.testing.assert_allclose(dc, np.eye(2), atol=1e-12)


def test_k1_independent_entries_match_the_report(design):
    rows = {r["entry"]: r for r in report_comparison(design)}
    for key in ("lqr.K[1,0]", "lqr.P[0,1]", "lqr.P[1,0]", "lqr_i.K[0,2]", "lqr_i.K[0,4]",
                "lqr_i.K[1,3]", "lqr_i.P[0,1]", "k_f"):
        assert rows[key]["match"], rows[key]
    for key in ("k3", "lqr.K[0,2]", "lqr.K[1,1]", "lqr_i.K[1,0]", "lqr_i.K[1,1]"):
        assert not rows[key]["match"] and rows[key]["why"], rows[key]
    assert design.lqr.K[0, 2] == pytest.approx(22.36, abs=0.005)   # eq. (45)'s 23,36 is a typo


@pytest.mark.parametrize("poles", [[-1.0, -2.0, -3.0], [-1 + 1j, -1 - 1j, -4.0], [-2.0, -2.0, -5.0]])
def test_place_puts_the_poles_where_asked(rig, poles):
    A, B, _ = part3_model(rig)
    K = place(A, B, poles, "x")
    np.testing.assert_allclose(sorted_c(np.linalg.eigvals(A - B @ K)), sorted_c(poles), atol=1e-8)


@pytest.mark.parametrize("output_set", ["full", "elev_travel"])
def test_observer_poles_are_the_designed_ones(design, output_set):
    ob = design.observers[output_set]
    A = part4_model(design.params)[0]
    np.testing.assert_allclose(sorted_c(np.linalg.eigvals(A - ob.L @ ob.C)), sorted_c(ob.poles),
                               rtol=1e-6)
    np.testing.assert_allclose(sorted_c(np.linalg.eigvals(ob.Phi)),
                               sorted_c(np.exp(ob.poles * design.dt)), rtol=1e-6)


def test_appendix_c_rule(design):
    r0 = design.lqr_i.poles[np.argmax(np.abs(design.lqr_i.poles))]
    full = design.observers["full"].poles.real
    np.testing.assert_allclose(np.sort(full)[::-1], -20 * abs(r0) * np.array([1, 1.15, 1.3, 1.45, 1.6, 1.75]))
    et = appendix_c_poles(r0, 6, slow=(0.25, 0.0001))
    assert et[0] == pytest.approx(-20 * abs(r0) * 0.25) and et[1] == pytest.approx(-20 * abs(r0) * 1.15e-4)
    # observers faster than the controller they serve
    assert np.max(full) < 10 * np.min(design.lqr_i.poles.real)


def test_kalman_is_stable_and_uses_the_noise_model(rig, lab_config):
    quiet = design_lab(rig, lab_config, measurement_var=np.full(3, 1e-8))
    noisy = design_lab(rig, lab_config, measurement_var=np.full(3, 1e-4))
    for d in (quiet, noisy):
        assert np.all(d.observers["kalman"].poles.real < 0)
    # more measurement noise -> a slower filter that trusts the model more
    assert np.abs(noisy.observers["kalman"].L).max() < np.abs(quiet.observers["kalman"].L).max()


def _bad(rig, case):
    A, B, C = part3_model(rig)
    A6, B6, _ = part4_model(rig)
    if case == "non_finite":
        lqr(A, B, [20, np.nan, 50], [0.1, 1])
    elif case == "shape":
        lqr(A, B, [20, 10], [0.1, 1])
    elif case == "q_not_psd":
        lqr(A, B, [20, -10, 50], [0.1, 1])
    elif case == "q_asym":
        lqr(A, B, [[1, 2, 0], [0, 1, 0], [0, 0, 1]], [0.1, 1])
    elif case == "r_not_pd":
        lqr(A, B, [20, 10, 50], [0.0, 1])
    elif case == "not_stabilisable":
        lqr(np.array([[1.0, 0], [0, -1]]), np.array([[0.0], [1.0]]), [1, 1], [1])
    elif case == "unobservable":
        place_observer(A6, output_matrix("elev_pitch"), -np.arange(1, 7.0), "observer", "elev_pitch")
    elif case == "unstable":
        place(A, B, [-1.0, -2.0, 0.5], "x")
    elif case == "pole_multiplicity":
        place(A, B, [-1.0, -1.0, -1.0], "x")
    elif case == "pole_conjugate":
        place(A, B, [-1 + 1j, -2.0, -3.0], "x")
    elif case == "placement":   # near-defective: scipy warns and the poles come out wrong
        place_observer(A6, output_matrix("elev_travel"),
                       [-1, -1 - 1e-7, -1 - 2e-7, -1 - 3e-7, -1 - 4e-7, -4], "x")
    elif case == "singular_reference":
        K = place(A, B, [-1.0, -2.0, -3.0], "x")
        reference_gain(A, B, K, np.array([[1.0, 0, 0], [1.0, 0, 0]]))   # the same output twice
    elif case == "lqr_unstable_weights":   # Q = 0 leaves the double integrator unstabilised
        lqr(A, B, [0.0, 0.0, 0.0], [0.1, 1])


@pytest.mark.parametrize("case,code,text", [
    ("non_finite", "non_finite", "NaN"),
    ("shape", "shape", "3 diagonal entries"),
    ("q_not_psd", "q_not_psd", "positive semidefinite"),
    ("q_asym", "q_not_psd", "symmetric"),
    ("r_not_pd", "r_not_pd", "positive definite"),
    ("not_stabilisable", "not_stabilisable", "not stabilisable"),
    ("unobservable", "unobservable", "rank 4 of 6"),
    ("unstable", "unstable", "not stable"),
    ("pole_multiplicity", "pole_multiplicity", "repeated 3 times"),
    ("pole_conjugate", "pole_conjugate", "no conjugate"),
    ("placement", "placement", "did not converge"),
    ("singular_reference", "singular_reference", "singular"),
    ("lqr_unstable_weights", "unstable", "not stable"),
])
def test_each_bad_design_gets_its_own_message(rig, case, code, text):
    with pytest.raises(DesignError, match=text) as exc:
        _bad(rig, case)
    assert exc.value.code == code


@pytest.mark.parametrize("patch,field", [
    ({"mode": "fly"}, "mode"),
    ({"lqr": {"q": "big"}}, "lqr.q"),
    ({"lqr": {"gain": 1}}, "lqr.gain"),
    ({"pd": {"kpp": True}}, "pd.kpp"),
    ({"rate_hz": 10.0}, "rate_hz"),
])
def test_bad_configuration_names_the_entry(patch, field):
    with pytest.raises(ConfigError) as exc:
        LabConfig().updated(patch)
    assert exc.value.field == field


@pytest.mark.parametrize("patch,field", [
    ({"lqr": {"q": [20, 10, float("nan")]}}, "lqr.q"),
    ({"lqr_i": {"r": [0.1, -3]}}, "lqr_i.r"),
    ({"pd": {"krp": 1.2}}, "pd.krp"),
    ({"observer": {"poles_full": [-1, -2, -3]}}, "observer.poles_full"),
    ({"observer": {"poles_elev_travel": [-1, -1, -1, -2, -3, -4]}}, "observer.poles_elev_travel"),
])
def test_bad_design_values_name_the_entry(rig, patch, field):
    with pytest.raises(DesignError) as exc:
        design_lab(rig, LabConfig().updated(patch))
    assert exc.value.field == field


@pytest.mark.parametrize("mode,final", [("lqr", {(0, 0): 1.0, (1, 1): 1.0}),
                                        ("lqr_i", {(0, 0): 1.0, (1, 1): 1.0}),
                                        ("pd", {(0, 1): 1.0, (1, 2): 1.0})])
def test_predicted_step_responses_reach_unit_dc_gain(design, mode, final):
    from backend.control.predict import step_responses, tracking_loop

    res = step_responses(design, mode, horizon=40.0, n=401)
    y = np.array(res["y"])
    for (i, o), v in final.items():
        assert y[i, o, -1] == pytest.approx(v, abs=0.02), (res["inputs"][i], res["outputs"][o])
    A = tracking_loop(design, mode)[0]
    assert np.all(np.linalg.eigvals(A).real < 0)
    if mode == "pd":   # the elevation block has the design's PID poles; pitch and travel couple
        np.testing.assert_allclose(sorted_c(np.linalg.eigvals(A[3:, 3:])), sorted_c(design.pd_poles[3:]),
                                   rtol=1e-6)


@pytest.mark.parametrize("outputs,ok", [(["e", "lam"], True), (["p", "lam"], False), (["p", "e"], False),
                                        (["lam"], False), (["p", "p"], False), (["q"], False)])
def test_custom_output_sets_are_checked_for_observability(rig, outputs, ok):
    cfg = LabConfig().updated({"estimator": "custom", "observer": {"custom_outputs": outputs}})
    if ok:
        ob = design_lab(rig, cfg).observers["custom"]
        assert ob.outputs == tuple(outputs) and np.all(ob.poles.real < 0)
    else:
        with pytest.raises(DesignError) as exc:
            design_lab(rig, cfg)
        assert exc.value.field == "observer.custom_outputs"
        if outputs == ["p", "e"]:
            assert "rank 4 of 6" in str(exc.value)
