"""The calibration wizard's backend: block fits, the rig file's writing and every refusal; the whole
wizard, on a simulated rig whose true V_s* and imbalance differ from its file, is walked by a person
in the browser (``tests/app/test_calibrate.py``), which shares this module's rig files and truth."""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from backend.bus.telemetry import pack_telemetry
from backend.runtime.calibration import Calibrator
from backend.runtime.hover_fit import (B_E, B_EDOT, B_OK, B_P, B_PDOT, B_VD, B_VS, BLOCK_S, LEVEL_E, LEVEL_EDOT,
                                       LEVEL_P, TRIM_PDOT, estimate, fit_blocks, level)
from backend.runtime.service import answer_calibration
from plant.params import RIGS_DIR, RigFileError, load_rig
from plant.rigfile import load_sim_truth, write_calibration

RATE = 500.0
TRUE_VS, TRUE_BIAS, NOISE = 7.25, 3.0e-3, 0.0015     # V, N m, rad: the truth the simulator flies


def rig_files(tmp: Path, name: str = "calibtest") -> tuple[Path, Path]:
    """A rig file (V_s* 6.88, no trim) and the simulator's truth beside it (V_s* 7.25, 3 mN m, noise)."""
    text = (RIGS_DIR / "default.toml").read_text().replace('name = "default"', f'name = "{name}"')
    rig, truth = tmp / "rig.toml", tmp / "truth.toml"
    rig.write_text(text)
    truth.write_text(re.sub(r"(?m)^v_s_star = [0-9.]+", f"v_s_star = {TRUE_VS}", text)
                     + f"\n[sim]\npitch_bias = {TRUE_BIAS}\nnoise_std = [{NOISE}, {NOISE}, {NOISE}]\n")
    return rig, truth


def true_trim(truth_file: Path) -> float:
    """The V_d that balances the truth's imbalance: pitch_bias / (l_p K_f)."""
    prm, sim = load_sim_truth(truth_file)
    return float(sim["pitch_bias"]) / prm.l1


# --- the block fit ---------------------------------------------------------------------------
def rows_of(t: np.ndarray, p, e, vs, vd, ok=1.0) -> np.ndarray:
    n = len(t)
    full = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (n,))  # noqa: E731
    return np.column_stack([t, full(p), full(e), np.zeros(n), full(vs), full(vd), full(ok)])


@pytest.mark.parametrize("slope_p, slope_e", [(0.0, 0.0), (0.01, -0.015), (-0.2, 0.3)])
def test_each_block_fits_the_mean_and_the_slope_through_noise(slope_p, slope_e):
    rng = np.random.default_rng(3)
    t = np.arange(0, 3.0, 1 / RATE)
    p = 0.01 + slope_p * (t % BLOCK_S) + rng.normal(0, 0.0015, len(t))
    e = -0.005 + slope_e * (t % BLOCK_S) + rng.normal(0, 0.0015, len(t))
    blocks = fit_blocks(rows_of(t, p, e, 7.0 + 0.01 * t, 0.1), BLOCK_S, RATE)
    assert len(blocks) == 5                               # six blocks, the last one still filling
    assert np.allclose(blocks[:, B_PDOT], slope_p, atol=0.006) and np.allclose(blocks[:, B_EDOT], slope_e, atol=0.006)
    assert np.allclose(blocks[:, B_VS], 7.0 + 0.01 * (np.arange(5) * BLOCK_S + BLOCK_S / 2), atol=1e-3)
    assert np.allclose(blocks[:, B_VD], 0.1) and (blocks[:, B_OK] == 1).all()


def test_a_block_missing_ticks_or_flown_otherwise_does_not_count():
    t = np.arange(0, 2.0, 1 / RATE)
    keep = ~((t > 0.5) & (t < 0.8))                       # telemetry lost for most of the second block
    ok = np.where((t > 1.1) & (t < 1.2), 0.0, 1.0)        # disarmed for a moment in the third
    blocks = fit_blocks(rows_of(t, 0.0, 0.0, 7.0, 0.0, ok)[keep], BLOCK_S, RATE)
    assert len(blocks) == 2 and list(blocks[:, B_OK]) == [1.0, 0.0]
    assert list(level(blocks, "hover")) == [True, False]


@pytest.mark.parametrize("col, value, hover, trim", [
    (B_E, 0.9 * LEVEL_E, True, True), (B_E, 1.1 * LEVEL_E, False, False), (B_EDOT, -1.1 * LEVEL_EDOT, False, False),
    (B_P, 1.1 * LEVEL_P, False, False), (B_PDOT, 1.1 * TRIM_PDOT, True, False), (B_PDOT, 0.9 * TRIM_PDOT, True, True)])
def test_a_block_is_level_only_within_every_bound(col, value, hover, trim):
    blk = np.zeros((1, 8))
    blk[0, B_OK], blk[0, col] = 1.0, value
    assert level(blk, "hover")[0] == hover and level(blk, "trim")[0] == trim


def test_the_estimate_is_the_mean_of_level_blocks_with_its_spread():
    blk = np.zeros((4, 8))
    blk[:, B_OK], blk[:, B_VS] = 1.0, [7.0, 7.2, 7.4, 99.0]
    blk[3, B_E] = 0.1                                     # not level: left out
    est = estimate(blk, "hover")
    assert est["blocks"] == 3 and est["value"] == pytest.approx(7.2)
    assert est["spread"] == pytest.approx(0.2) and est["sem"] == pytest.approx(0.2 / math.sqrt(3))


# --- the rig file ---------------------------------------------------------------------------------
WHEN = datetime(2026, 12, 14, 21, 5, 6, tzinfo=timezone.utc)


def test_saving_changes_only_the_entries_with_a_comment_and_keeps_a_dated_backup(tmp_path):
    rig, _ = rig_files(tmp_path)
    before = rig.read_text()
    new, backup = write_calibration(rig, {"v_s_star": 7.1234, "v_d_trim": -0.05}, "tess", WHEN)
    assert backup.name == "rig.20261214-210506.toml.bak" and backup.read_text() == before
    after = rig.read_text()
    assert "# calibrated by tess at 2026-12-14 21:05:06 UTC: v_s_star 6.88 -> 7.123, v_d_trim 0 -> -0.05" in after
    # every other line (comments included) as it was: only the two entries changed, one comment added
    gone = [ln for ln in before.splitlines() if ln not in after.splitlines()]
    assert [ln.split("=")[0].strip() for ln in gone] == ["v_s_star", "v_d_trim"]
    assert len(after.splitlines()) == len(before.splitlines()) + 1
    assert new == load_rig(rig) and (new.v_s_star, new.v_d_trim) == (7.1234, -0.05)
    assert replace(new, v_s_star=6.88, v_d_trim=0.0) == load_rig(backup_as_rig(backup, tmp_path))
    _, second = write_calibration(rig, {"v_s_star": 7.0}, "tess", WHEN)       # same second: its own backup
    assert second.name == "rig.20261214-210506-1.toml.bak" and backup.read_text() == before


def backup_as_rig(backup: Path, tmp: Path) -> Path:
    copy = tmp / "backup-copy.toml"
    copy.write_text(backup.read_text())
    return copy


def test_a_rig_file_without_the_entries_gets_them(tmp_path):
    rig = tmp_path / "bare.toml"
    rig.write_text('name = "bare"\n\n[limits]\nv_max = 5.0\n')
    new, _ = write_calibration(rig, {"v_d_trim": 0.12}, "ta@lab", WHEN)
    assert new.v_d_trim == 0.12 and tomllib.loads(rig.read_text())["calibration"]["v_d_trim"] == 0.12


@pytest.mark.parametrize("values, who", [
    ({"v_s_star": float("nan")}, "tess"), ({"v_s_star": 12.0}, "tess"), ({"v_s_star": "7"}, "tess"),
    ({"e_off_deg": 30.0}, "tess"), ({}, "tess"), ({"v_s_star": 7.0}, "tess\n[hil]"), ({"v_s_star": 7.0}, ""),
    ({"v_s_star": 7.0}, "x" * 65), ({"v_d_trim": True}, "tess")])
def test_bad_values_or_names_write_nothing(tmp_path, values, who):
    rig, _ = rig_files(tmp_path)
    before = rig.read_text()
    with pytest.raises(RigFileError):
        write_calibration(rig, values, who, WHEN)
    assert rig.read_text() == before and sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml", "truth.toml"]


def test_a_rig_file_that_does_not_load_is_not_rewritten(tmp_path):
    rig = tmp_path / "broken.toml"
    rig.write_text("[calibration\nv_s_star = 6\n")
    with pytest.raises(RigFileError, match="cannot read"):
        write_calibration(rig, {"v_s_star": 7.0}, "tess", WHEN)
    assert rig.read_text() == "[calibration\nv_s_star = 6\n" and len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize("sim", ["pitch_bias = 1.0", "pitch_bias = 'a'", "noise_std = [0.1, 0, 0]",
                                 "noise_std = [0.001]", "friction = 1"])
def test_the_simulators_truth_refuses_bad_sim_entries(tmp_path, sim):
    path = tmp_path / "t.toml"
    path.write_text(f'name = "t"\n[sim]\n{sim}\n')
    with pytest.raises(RigFileError, match=r"\[sim\]"):
        load_sim_truth(path)


# --- requests, against a service that is not there --------------------------------------------
class FakeService:
    def __init__(self, design) -> None:
        self.design, self.lease, self.asked = design, None, []

    def loop_request(self, kind: str):
        self.asked.append(kind)
        return ("zeroed", 10, "")

    def design_for(self, params):
        from backend.control.designs import design_lab

        return design_lab(params, self.design.config)

    def install(self, design, patch):
        self.design = design
        return {"ok": True, "applied_seq": 11}


@pytest.fixture(scope="module")
def design():
    from backend.control.config import load_config
    from backend.control.designs import design_lab

    return design_lab(load_rig(), load_config().updated({"mode": "feedforward"}))


def feed(cal: Calibrator, seconds: float, armed: bool, mode: str = "feedforward", vs: float = 7.0,
         e: float = 0.0, t0: float = 0.0, lam_rate: float = 0.0) -> None:
    for k in range(int(seconds * RATE)):
        t = t0 + k / RATE
        cal.on_telemetry(pack_telemetry(t, k, 0, (0.0, e, lam_rate * t), (0.0,) * 6, (0.0,) * 6,
                                        (vs / 2, vs / 2), mode, "derivative", armed))


def ask(cal: Calibrator, body) -> tuple[bool, dict]:
    ok, data = answer_calibration(cal, body if isinstance(body, bytes) else json.dumps(body).encode())
    return ok, json.loads(data)


@pytest.mark.parametrize("body, code, field", [
    (b"not json", "malformed", ""), (b"[1]", "malformed", ""), ({"do": "fly"}, "malformed", "do"),
    ({"do": 3}, "malformed", ""), ({"do": "state", "extra": 1}, "malformed", ""),
    ({"do": "measure", "step": "pitch"}, "malformed", "step"),
    ({"do": "measure", "step": "hover", "seconds": 1000}, "malformed", "seconds"),
    ({"do": "measure", "step": "hover", "seconds": "10"}, "malformed", "seconds"),
    ({"do": "save", "who": "a\nb"}, "malformed", "who"), ({"do": "save"}, "malformed", "who"),
    ({"do": "review"}, "not_measured", ""), ({"do": "__init__"}, "malformed", "do")])
def test_bad_requests_get_their_code_and_change_nothing(design, body, code, field):
    cal = Calibrator(FakeService(design), "/nowhere/rig.toml", lambda ev: None)
    feed(cal, 0.2, armed=False)
    ok, reply = ask(cal, body)
    assert not ok and reply["error"]["code"] == code and reply["error"]["field"] == field, reply
    assert cal.steps == {"rest": {}, "hover": {}, "trim": {}} and cal.service.asked == []


def test_what_is_refused_while_armed_disarmed_moving_or_in_another_mode(design):
    cal = Calibrator(FakeService(design), "/nowhere/rig.toml", lambda ev: None)
    assert ask(cal, {"do": "zero"})[1]["error"]["code"] == "no_telemetry"
    feed(cal, 1.2, armed=True)
    assert ask(cal, {"do": "zero"})[1]["error"]["code"] == "armed"
    feed(cal, 1.2, armed=True, mode="lqr_i", t0=1.2)
    assert ask(cal, {"do": "measure", "step": "hover"})[1]["error"]["code"] == "mode"
    feed(cal, 1.2, armed=False, t0=2.4, lam_rate=0.1)     # disarmed, but the arm still turns
    assert ask(cal, {"do": "measure", "step": "hover"})[1]["error"]["code"] == "not_flying"
    assert ask(cal, {"do": "zero"})[1]["error"]["code"] == "moving"
    assert cal.service.asked == []
    feed(cal, 1.2, armed=False, t0=3.6, e=-0.5149)
    ok, reply = ask(cal, {"do": "zero"})
    assert ok and cal.service.asked == ["zero"] and reply["state"]["steps"]["rest"]["checking"]


def test_leases_are_obeyed(design):
    from backend.bus.commands import LeaseCheck, lease_key

    svc = FakeService(design)
    svc.lease = LeaseCheck("the lab's secret", "default")
    svc.lease.heard(b'{"state": "leased", "epoch": 4}')
    cal = Calibrator(svc, "/nowhere/rig.toml", lambda ev: None)
    feed(cal, 1.2, armed=False, e=-0.5149)
    assert ask(cal, {})[0]                                  # anyone may look
    for bad in ({"epoch": 3, "lease": lease_key("the lab's secret", "default", 3)},   # an old lease's
                {"epoch": 4},                                                        # the public epoch alone
                {"epoch": 4, "lease": lease_key("a guess", "default", 4)},
                {"epoch": 4, "lease": lease_key("the lab's secret", "other", 4)}):   # another rig's
        reply = ask(cal, {"do": "zero", **bad})[1]
        assert reply["error"]["code"] == "no_lease", bad
    assert svc.asked == []                                  # nothing done
    assert ask(cal, {"do": "zero", "epoch": 4, "lease": lease_key("the lab's secret", "default", 4)})[0]
    assert svc.asked == ["zero"]


def test_a_measurement_in_feed_forward_gives_the_mean_volts_and_save_needs_a_landing(design, tmp_path):
    rig, _ = rig_files(tmp_path)
    events: list[dict] = []
    cal = Calibrator(FakeService(design), str(rig), events.append)
    feed(cal, 0.2, armed=True)
    assert ask(cal, {"do": "measure", "step": "hover", "seconds": 2})[0]
    feed(cal, 3.0, armed=True, vs=7.3, t0=0.2)
    ok, reply = ask(cal, {})
    hover = reply["state"]["steps"]["hover"]
    assert not hover["running"] and hover["value"] == pytest.approx(7.3) and hover["blocks"] >= 4
    assert ask(cal, {"do": "save", "who": "tess"})[1]["error"]["code"] == "armed"
    ok, reply = ask(cal, {"do": "review"})
    assert ok and reply["review"]["new"]["v_s_star"] == 7.3 and reply["review"]["old"]["v_s_star"] == 6.88
    assert reply["review"]["new"]["K1"] == pytest.approx(reply["review"]["old"]["K1"] * 6.88 / 7.3)
    feed(cal, 0.3, armed=False, t0=3.2)
    ok, reply = ask(cal, {"do": "save", "who": "tess"})
    assert ok and load_rig(rig).v_s_star == 7.3 and cal.service.design.params.v_s_star == 7.3
    assert events[-1]["event"] == "calibrated" and events[-1]["changes"] == {"v_s_star": [6.88, 7.3]}
    assert len(list(tmp_path.glob("rig.*.toml.bak"))) == 1
