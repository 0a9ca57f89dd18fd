"""Fuzzing every JSON command and configuration entry: random nesting, types, sizes and numbers.

Commands go through the loop's own entry point (:meth:`RealtimeLoop.submit`, what the bus
callback calls) into a loop ticking on a simulated clock; configuration patches through the
service's :meth:`ConfigService.answer`, what the queryables call. The loop must keep ticking
with finite volts within v_max, and every reply must be ok or carry a documented code.
"""

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.control.config import LabConfig
from backend.control.pipeline import Pipeline
from backend.runtime.loop import RealtimeLoop
from backend.runtime.service import ConfigService
from plant.io.sim_plant import SimPlant
from plant.sim.simulator import SimConfig
from tests.runtime.test_config_input import ImmediateLoop
from tests.runtime.test_loop import Bus, FakeClock

DOCUMENTED = {"non_finite", "shape", "q_not_psd", "r_not_pd", "not_stabilisable", "unobservable", "unstable",
              "pole_multiplicity", "pole_conjugate", "placement", "singular_reference", "config", "malformed",
              "timeout", "replay"}
QUIET = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-10**400, max_value=10**400),
                    st.floats(-2, 2), st.sampled_from([0, 1, -1, 0.5, 1e308, -1e-320]))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=20))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=6),
                                                            st.dictionaries(st.text(max_size=8), inner, max_size=5)),
                           max_leaves=30)


def dumps(obj) -> bytes:
    """JSON as a hostile sender writes it: NaN, Infinity and 400-digit integers included."""
    return json.dumps(obj, allow_nan=True).encode()


deep = st.integers(1, 3000).map(lambda n: b'{"x": ' + b"[" * n + b"]" * n + b"}")
command_payloads = st.one_of(
    json_values.map(dumps),
    st.fixed_dictionaries({"x": json_values, "y": json_values}, optional={"held": json_values,
                                                                         "client": json_values}).map(dumps),
    st.dictionaries(st.sampled_from(["p_c", "edot_c", "e_c", "lamdot_c", "vs_ff", "vd_ff", "client", "warp"]),
                    json_values, max_size=6).map(dumps),
    st.binary(max_size=64), deep,
    st.integers(0, 5000).map(lambda n: b'{"x": 0, "y": 0, "held": true, "pad": "' + b"z" * n + b'"}'),
)


@pytest.fixture(scope="module")
def loop(rig, default_design):
    d = default_design
    clk = FakeClock()
    lp = RealtimeLoop(SimPlant(rig, d.dt, SimConfig()), Pipeline(d), Bus(), d.dt, spin_s=0.0,
                      clock=clk.clock, sleep=clk.sleep)
    lp.pipe.arm()
    return lp


@settings(max_examples=100, deadline=None, suppress_health_check=QUIET)
@given(kind=st.sampled_from(["joystick", "reference", "arm", "kill", "manoeuvre", "x" * 100]),
       payload=command_payloads)
def test_no_command_stops_the_loop_or_reaches_the_motors_unchecked(loop, kind, payload):
    seq = loop.seq
    loop.submit(kind, payload)
    loop.tick(seq * loop.dt)
    assert loop.seq == seq + 1
    vf, vb = loop.plant.last_volts
    assert math.isfinite(vf) and math.isfinite(vb) and max(abs(vf), abs(vb)) <= loop.plant.params.v_max
    assert not loop.pipe.latched & 1                   # no command makes anything non-finite


def value_for(default):
    """Values for one entry: mostly of its own type and near its scale, sometimes anything."""
    wild = json_values
    if isinstance(default, bool):
        return st.one_of(st.booleans(), wild)
    if isinstance(default, float):
        near = st.floats(-3 * abs(default) - 1, 3 * abs(default) + 1)
        return st.one_of(near, near, near, numbers, wild)
    if isinstance(default, str):
        return st.one_of(st.sampled_from(["lqr", "lqr_i", "pd", "feedforward", "full", "kalman", "custom",
                                          "pid", "joystick", "derivative", "elev_travel"]), wild)
    if isinstance(default, list):
        pole = st.one_of(st.floats(-60, 5), st.lists(st.floats(-60, 60), min_size=2, max_size=2))
        weights = st.lists(st.floats(-1, 200), min_size=0, max_size=7)
        return st.one_of(weights, weights, st.lists(pole, max_size=7), st.lists(st.lists(numbers, max_size=6),
                                                                                 max_size=6), wild)
    return wild


DEFAULTS = LabConfig().to_dict()
entry_patches = st.sampled_from(sorted(DEFAULTS)).flatmap(
    lambda name: st.fixed_dictionaries({name: (
        st.fixed_dictionaries({}, optional={k: value_for(v) for k, v in DEFAULTS[name].items()})
        if isinstance(DEFAULTS[name], dict) else value_for(DEFAULTS[name]))}))


@pytest.fixture(scope="module")
def service(default_design):
    return ConfigService(default_design, ImmediateLoop(), None, lambda obj: None)


@settings(max_examples=60, deadline=None, suppress_health_check=QUIET)
@given(body=st.one_of(entry_patches.map(lambda p: {"set": p}), st.dictionaries(st.text(max_size=8), json_values,
                                                                               max_size=3)),
       kind=st.sampled_from(("config", "config/set", "design")))
def test_every_configuration_reply_is_ok_or_a_documented_code(service, body, kind):
    before = service.design
    ok, data = service.answer(dumps(body), kind)
    reply = json.loads(data)
    if ok:
        assert reply["ok"] is True
        json.dumps(reply, allow_nan=False)             # what was applied is finite everywhere
    else:
        assert reply["error"]["code"] in DOCUMENTED, reply
        assert service.design is before                # nothing applied
