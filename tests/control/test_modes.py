"""The table of controller modes: what it holds, that every site registers each mode, that a mode
added to the table alone reaches the wire and the console, and that the documentation says what it says."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from backend.control import modes
from backend.control.config import MODES as CONFIG_MODES
from backend.control.config import LabConfig
from backend.control.designs import LAWS, design_lab
from backend.control.modes import MODE, MODES, NAMES, WIRE_NAMES, Mode, Stick, check
from backend.control.predict import tracking_loop
from plant.model import PART3_STATES
from plant.params import load_rig
from plant.signals import STATE
from tests.docs.texts import everything

ROOT = Path(__file__).resolve().parents[2]


def test_the_modes_keep_their_names_order_labels_and_wire_indices():
    assert [(m.name, m.label, m.wire) for m in MODES] == [
        ("feedforward", "Feed-forward (Part 1)", 0), ("pd", "PD + P (Part 2)", 1),
        ("lqr", "LQR (Part 3)", 2), ("lqr_i", "LQR + I (Part 3)", 3)]
    assert WIRE_NAMES == NAMES == CONFIG_MODES
    assert [m.name for m in MODES if m.rate] == ["lqr", "lqr_i"]
    assert [m.name for m in MODES if m.manoeuvres] == ["pd", "lqr", "lqr_i"]
    assert [m.name for m in MODES if m.follows_e_c] == ["pd"]
    assert MODE["lqr"].states == tuple(STATE[i].name for i in PART3_STATES)
    assert MODE["lqr_i"].states == (*MODE["lqr"].states, "gamma", "zeta")


@pytest.fixture(scope="module")
def designs():
    rig = load_rig("default")
    return {m.name: design_lab(rig, LabConfig().updated({"mode": m.name})) for m in MODES}


def test_every_mode_has_its_law_and_no_law_lacks_a_mode(designs):
    assert list(LAWS) == list(NAMES)
    for m in MODES:
        law, d = LAWS[m.name], designs[m.name]
        assert (law.gains is not None) == m.designed == (law.loop is not None), m.name
        vf, vb = law.controller(d).step(np.zeros(6), np.zeros(6), 1.0)     # hover: V_s* shared
        assert vf + vb == pytest.approx(d.params.v_s_star), m.name
        if m.designed:
            assert list(law.gains(d)) == [entry for entry, _ in m.gains], m.name
            ins = tracking_loop(d, m.name)[3]
            assert ins and set(ins) <= set(m.references), m.name


@pytest.mark.parametrize("broken,why", [
    (lambda t: t + (dataclasses.replace(t[2], name="lqr2"),), "wire"),
    (lambda t: t + (dataclasses.replace(t[2], wire=4),), "repeat"),
    (lambda t: (dataclasses.replace(t[0], references=("q_c",)),) + t[1:], "unknown references"),
    (lambda t: (dataclasses.replace(t[0], rate=True),) + t[1:], "rate mode"),
    (lambda t: (dataclasses.replace(t[0], manoeuvres=True),) + t[1:], "elevation reference"),
    (lambda t: (dataclasses.replace(t[0], joystick=(Stick("p_c", "x", "joystick.pitch_max"),)),) + t[1:], "stick"),
    (lambda t: (dataclasses.replace(t[0], gains=(("K", "matrix"),)),) + t[1:], "poles"),
])
def test_an_inconsistent_table_is_refused(broken, why):
    check(MODES)
    with pytest.raises(ValueError, match=why):
        check(broken(MODES))


def test_the_control_table_imports_nothing_heavy():
    code = ("import sys, backend.control.modes\n"
            "print(sorted(m for m in ('numpy', 'scipy', 'control') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def test_the_docs_list_the_table_s_modes():
    text = everything()
    rows = re.search(r"\| mode \| part \| law \|\n\|---\|---\|---\|\n((?:\|.*\n)+)", text).group(1)
    listed = [tuple(c.strip().strip("`") for c in row.split("|")[1:3]) for row in rows.splitlines()]
    assert listed == [(m.name, m.part) for m in MODES]
    wire = re.search(r"\| `mode`, `estimator`, `armed` \| uint8 \| — \| indices into `([^`]*)`", text).group(1)
    assert wire.split(", ") == list(WIRE_NAMES)


NEW_MODE = textwrap.dedent('''
    import dataclasses, json
    from concurrent.futures import ThreadPoolExecutor
    import backend.control.modes as modes

    # a mode in this table alone: the LQR's law under another name, label and wire index
    new = dataclasses.replace(modes.MODE["lqr"], name="lqr_slow", label="LQR slow (Part 9)", wire=4)
    modes.MODES = modes.MODES + (new,)
    modes.MODE, modes.NAMES, modes.WIRE_NAMES = modes.index(modes.MODES)
    from backend.control import designs
    designs.LAWS["lqr_slow"] = designs.LAWS["lqr"]

    import jsonschema, numpy as np, viser
    from backend.bus.design_wire import design_to_dict
    from backend.bus.schemas import JSON_SCHEMAS
    from backend.bus.telemetry import TELEMETRY_MSG, pack_telemetry, unpack_telemetry
    from backend.control.config import LabConfig
    from backend.control.controllers import joystick_reference
    from backend.control.pipeline import Pipeline
    from backend.control.predict import step_responses
    from backend.foxglove.params import DESIGN_ENTRIES
    from plant.params import load_rig
    from app.console.plots import PLOTS, traces_for
    from app.console.tuning import TuningPanel

    cfg = LabConfig().updated({"mode": "lqr_slow"})
    d = designs.design_lab(load_rig("default"), cfg)
    wire = design_to_dict(d)
    jsonschema.validate(json.loads(json.dumps(wire)), JSON_SCHEMAS["ConfigChanged"]["properties"]["design"])
    tel = pack_telemetry(0.0, 1, 0, [0] * 3, [0] * 6, [0] * 6, [0] * 2, "lqr_slow", "derivative", True)
    pipe = Pipeline(d)
    pipe.arm()
    volts = pipe.tick(np.zeros(3), joystick_reference("lqr_slow", 0.2, -0.3, cfg.joystick, cfg.feedforward)).volts

    class Link:                      # the configuration service's replies, without a bus
        def get_config(self):
            return {"ok": True, "version": 1, "config": cfg.to_dict(), "design": wire,
                    "step": step_responses(d, "lqr_slow")}
        def preview(self, draft):
            return self.get_config()

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        panel = TuningPanel(server, Link(), ThreadPoolExecutor(1))
        console = {"options": list(panel.mode.options), "value": panel.mode.value,
                   "gains": panel.gains.content, "step": list(panel._step_names)}
    finally:
        server.stop()
    print(json.dumps({
        "wire_byte": tel[-3], "unpacked": unpack_telemetry(tel).mode, "msg": "4 lqr_slow" in TELEMETRY_MSG,
        "section": wire["lqr_slow"] == wire["lqr"], "closed_loop": wire["closed_loop"]["lqr_slow"],
        "poles": wire["closed_loop"]["poles"], "states": wire["names"].get("lqr_slow_states"),
        "schema": sorted(JSON_SCHEMAS["ConfigChanged"]["properties"]["design"]["properties"]),
        "foxglove": [e for e in DESIGN_ENTRIES if e.startswith("lqr_slow.")],
        "volts": list(volts), "traces": [t.column for p in PLOTS for t in traces_for("lqr_slow", p.traces)
                                          if t.role == "reference"],
        "console": console}))
''')


def test_a_mode_added_to_the_table_alone_reaches_the_wire_and_the_console():
    import json

    out = subprocess.run([sys.executable, "-c", NEW_MODE], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["wire_byte"] == 4 and got["unpacked"] == "lqr_slow" and got["msg"]
    assert got["section"] and got["closed_loop"] == got["poles"]
    assert got["states"] == ["p", "pdot", "edot"]
    assert "lqr_slow" in got["schema"]
    assert got["foxglove"] == ["lqr_slow.K", "lqr_slow.P", "lqr_slow.poles"]
    assert np.all(np.isfinite(got["volts"])) and got["volts"] != [0.0, 0.0]
    assert got["traces"] and {c[2:] for c in got["traces"]} <= {"p_c", "edot_c"}
    console = got["console"]
    assert console["options"] == [m.label for m in MODES] + ["LQR slow (Part 9)"]
    assert console["value"] == "LQR slow (Part 9)"
    assert "LQR slow (Part 9)" in console["gains"] and 'data-matrix="K"' in console["gains"]
    assert console["step"] == [f"{w}: {n}" for w in ("draft", "active") for n in ("p from p_c", "ė from ė_c")]


def test_the_console_offers_today_s_modes_in_today_s_order():
    from app.console.tuning import diagonal, mode_labels

    assert list(mode_labels().values()) == ["Feed-forward (Part 1)", "PD + P (Part 2)", "LQR (Part 3)",
                                            "LQR + I (Part 3)"]
    assert diagonal(["p_c", "edot_c"], ["p", "edot"]) == [(0, 0), (1, 1)]
    assert diagonal(["lamdot_c", "e_c"], ["p", "lamdot", "e"]) == [(0, 1), (1, 2)]
    assert isinstance(modes.MODE["pd"], Mode)
