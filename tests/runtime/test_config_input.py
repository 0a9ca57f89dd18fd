"""Every configuration entry is checked; bad input gets its documented code and nothing is applied."""

import json

import numpy as np
import pytest

from backend.control.config import ConfigError, LabConfig, load_config
from backend.runtime.service import ConfigService

HUGE_INT = "1" + "0" * 400


class ImmediateLoop:
    """The loop end of the control pipe: applies each design at once."""

    def __init__(self) -> None:
        self.ready, self.sent = [], []

    def send(self, msg) -> None:
        self.sent.append(msg)
        self.ready.append(("applied", msg[2], 100 + len(self.sent)))

    def poll(self, timeout: float = 0.0) -> bool:
        return bool(self.ready)

    def recv(self):
        return self.ready.pop(0)


@pytest.fixture
def service(default_design):
    return ConfigService(default_design, ImmediateLoop(), None, lambda obj: None)


def ask(service, payload: bytes | dict, kind: str = "config/set") -> tuple[bool, dict]:
    data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
    ok, reply = service.answer(data, kind)
    return ok, json.loads(reply)


@pytest.mark.parametrize("payload,code,field", [
    (b'{"set": {"joystick": {"pitch_max": NaN}}}', "non_finite", "joystick.pitch_max"),
    (b'{"set": {"joystick": {"edot_max": Infinity}}}', "non_finite", "joystick.edot_max"),
    (b'{"set": {"feedforward": {"k_y": -Infinity}}}', "non_finite", "feedforward.k_y"),
    (b'{"set": {"pd": {"pitch_ref_limit": NaN}}}', "non_finite", "pd.pitch_ref_limit"),
    (b'{"set": {"pd": {"kpp": ' + HUGE_INT.encode() + b'}}}', "non_finite", "pd.kpp"),
    ({"set": {"joystick": {"dead_zone": -1}}}, "config", "joystick.dead_zone"),
    ({"set": {"joystick": {"dead_zone": 1.0}}}, "config", "joystick.dead_zone"),
    ({"set": {"joystick": {"pitch_max": 3.0}}}, "config", "joystick.pitch_max"),
    ({"set": {"feedforward": {"k_x": 100}}}, "config", "feedforward.k_x"),
    ({"set": {"observer": {"scale": 0}}}, "config", "observer.scale"),
    ({"set": {"kalman": {"process_std": [1, 1]}}}, "config", "kalman.process_std"),
    ({"set": {"estimator": "full", "observer": {"poles_full": [[-20, 5], [-20, -4], -30, -35, -40, -45]}}},
     "pole_conjugate", "observer.poles_full"),
    ({"set": {"observer": {"poles_full": [[-20, 5, 1], -30, -35, -40, -45, -50]}}}, "config", "observer.poles_full"),
    ({"set": {"lqr": {"q": [[[1]]]}}}, "config", "lqr.q"),
    ({"set": {"lqr": {"q": list(range(50))}}}, "config", "lqr.q"),
    (b'{"set": ' + b"[" * 20000 + b"]" * 20000 + b"}", "malformed", ""),
    (b'{"set": ' + b"[" * 100000 + b"]" * 100000 + b"}", "malformed", ""),
    (b'{"set": {"mode": "lqr"', "malformed", ""),
])
def test_bad_input_gets_its_code_and_nothing_is_applied(service, payload, code, field):
    before = service.design
    ok, reply = ask(service, payload)
    assert not ok and reply["error"]["code"] == code and reply["error"]["field"] == field, reply
    assert service.design is before and service.control.sent == []
    ok, now = ask(service, b"", "config")       # and the queryable keeps answering
    assert ok and now["version"] == 0
    ok, _ = ask(service, payload, "design")
    assert not ok


def test_complex_observer_poles_in_the_documented_form_are_placed(service):
    poles = [[-20, 5], [-20, -5], -30, -35, -40, -45]
    ok, reply = ask(service, {"set": {"estimator": "full", "observer": {"poles_full": poles}}})
    assert ok, reply
    got = np.sort_complex(np.array([complex(*p) for p in reply["design"]["observer"]["full"]["poles"]]))
    want = np.sort_complex(np.array([complex(*p) if isinstance(p, list) else p for p in poles]))
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert reply["config"]["observer"]["poles_full"][0] == [-20.0, 5.0]


def test_the_lab_file_passes_its_own_checks_and_a_bad_file_names_the_entry(tmp_path):
    assert load_config() == LabConfig()
    bad = tmp_path / "bad.toml"
    bad.write_text("[joystick]\ndead_zone = 1.5\n")
    with pytest.raises(ConfigError) as exc:
        load_config(bad)
    assert exc.value.field == "joystick.dead_zone"
