"""Foxglove parameters: the configuration reply as parameters, and what a client's set may carry."""

from __future__ import annotations

import math

import pytest

from backend.control.config import LabConfig
from backend.foxglove.params import MAX_ARRAY, MAX_NAMES, ParameterError, lab_parameters, patch_from
from backend.foxglove.playback import status_ok

CONFIG = LabConfig().to_dict()
DESIGN = {"K1": 0.576, "lqr": {"K": [[0.0, 0.0, 22.36], [4.47, 5.05, 0.0]], "poles": [[-1.0, 0.5], [-1.0, -0.5]]}}


def test_every_configuration_entry_is_a_parameter_and_the_design_beside_it():
    params = lab_parameters(CONFIG, DESIGN)
    assert params["config.lqr.q"].get_value() == [20.0, 10.0, 50.0]
    assert params["config.mode"].get_value() == "lqr_i" and params["config.pd.travel_loop"].get_value() is True
    assert params["config.rate_hz"].get_value() == 500.0 and isinstance(params["config.rate_hz"].get_value(), float)
    assert params["design.lqr.K"].get_value() == DESIGN["lqr"]["K"] and params["design.K1"].get_value() == 0.576
    assert {n for n in params if n.startswith("config.")} == {f"config.{k}" for k in _leaves(CONFIG)}


def _leaves(tree, prefix=""):
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield prefix + k


def test_a_set_becomes_one_nested_patch():
    patch = patch_from([("config.lqr.q", [1, 2, 3]), ("config.lqr.r", [0.5, 1]), ("config.mode", "lqr")], CONFIG)
    assert patch == {"lqr": {"q": [1, 2, 3], "r": [0.5, 1]}, "mode": "lqr"}


@pytest.mark.parametrize("sets,error", [
    ([], "no parameters"),
    ([("design.lqr.K", [1.0])], "read only"),
    ([("config.nonsense", 1.0)], "unknown parameter"),
    ([("config.lqr", 1.0)], "unknown parameter"),                  # a table, not an entry
    ([("config." + "x" * 200, 1.0)], "at most"),
    ([("config.pd.kpp", math.nan)], "not a finite number"),
    ([("config.pd.kpp", math.inf)], "not a finite number"),
    ([("config.lqr.q", [1.0, math.nan, 2.0])], "not a finite number"),
    ([("config.lqr.q", [[1.0, 0.0], [0.0, 1.0]])], "nested"),
    ([("config.lqr.q", [1.0] * (MAX_ARRAY + 1))], "at most"),
    ([("config.pd.kpp", {"a": 1})], "a number"),
    ([("config.pd.kpp", b"\x00")], "a number"),
    ([("config.pd.kpp", 1.0)] * (MAX_NAMES + 1), "at most"),
])
def test_what_the_service_should_never_see_is_refused_here(sets, error):
    with pytest.raises(ParameterError, match=error):
        patch_from(sets, CONFIG)


@pytest.mark.parametrize("status,ok", [
    ({"t": 1.0, "duration": 5.0, "paused": False, "speed": 1.0}, True),
    ({"t": "1", "duration": 5.0, "paused": False, "speed": 1.0}, False),
    ({"t": math.nan, "duration": 5.0, "paused": False, "speed": 1.0}, False),
    ({"t": 1.0, "duration": 5.0, "paused": "no", "speed": 1.0}, False),
    ({"t": True, "duration": 5.0}, False),
    ([1, 2], False),
    (None, False),
])
def test_a_replay_status_from_the_bus_is_checked_before_use(status, ok):
    assert status_ok(status) is ok


def test_tuning_is_refused_on_a_lab_with_sign_in_and_kept_on_an_open_one():
    from backend.foxglove.params import TuningRefused, check_tuning

    check_tuning(True, signed_in=False)              # an open lab: Foxglove may tune
    check_tuning(False, signed_in=True)              # a signed-in lab: read only is fine
    with pytest.raises(TuningRefused, match="lease") as err:
        check_tuning(True, signed_in=True)
    assert err.value.user_facing and "console" in str(err.value)


def test_helilab_foxglove_allow_tuning_with_a_lab_file_stops_before_it_connects(tmp_path, capsys):
    """Nothing is opened: the refusal is the command's first act (exit 2, its message)."""
    from backend.access.acl import LabAccess
    from backend.cli import main

    LabAccess.create(tmp_path / "access.json", ["default"])
    code = main(["foxglove", "--allow-tuning", "--lab-config", str(tmp_path / "access.json"),
                 "--connect", "tcp/127.0.0.1:1"])
    assert code == 2 and "--allow-tuning" in capsys.readouterr().err
