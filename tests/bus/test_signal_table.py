"""One signal table: the telemetry message, its struct, exports, schemas and console columns agree."""

from __future__ import annotations

import doctest
import re

import numpy as np
import pytest

from backend.bus import telemetry as tmsg
from backend.control.config import ESTIMATORS, MODES
from backend.control.signals import REFERENCE
from plant.signals import INPUT, OUTPUT, STATE

rng = np.random.default_rng(7)


def random_tick(seq: int) -> dict:
    f32 = lambda n: rng.uniform(-3, 3, n).astype(np.float32).astype(float).tolist()  # noqa: E731
    return {"t": seq * 0.002, "seq": seq, "flags": int(rng.integers(0, 32)), "y": f32(len(OUTPUT)),
            "xhat": f32(len(STATE)), "r": f32(len(REFERENCE)), "u": f32(len(INPUT)),
            "mode": MODES[seq % len(MODES)], "estimator": ESTIMATORS[seq % len(ESTIMATORS)], "armed": bool(seq % 2)}


@pytest.mark.parametrize("seq", [0, 1, 7, 2**31, 2**32 - 1])
def test_pack_unpack_is_exact(seq):
    tick = random_tick(seq)
    data = tmsg.pack_telemetry(**tick)
    assert len(data) == tmsg.TELEMETRY_SIZE
    assert tmsg.unpack_telemetry(data).to_dict() == tick
    assert tmsg.telemetry_time(data) == tick["t"]


def test_message_text_lists_every_signal_in_table_order():
    """The ROS 2 message text names each field with the length and the entries of its table."""
    lines = [ln for ln in tmsg.TELEMETRY_MSG.splitlines() if ln and not ln.startswith("#")]
    assert [ln.split()[1] for ln in lines] == [f.name for f in tmsg.FIELDS]
    for field, table in (("y", OUTPUT), ("xhat", STATE), ("r", REFERENCE), ("u", INPUT)):
        line = next(ln for ln in lines if ln.split()[1] == field)
        assert line.startswith(f"float32[{len(table)}] {field}")
        assert re.findall(r"(\w+) \[", line.split("#", 1)[1]) == list(table.names)
    for name in MODES + ESTIMATORS:
        assert name in tmsg.TELEMETRY_MSG


def test_struct_size_follows_the_message_text():
    """Summing the sizes the text declares gives the struct's size (plus the 4-byte CDR header)."""
    size = {"float64": 8, "float32": 4, "uint32": 4, "uint8": 1}
    total = 4
    for ln in tmsg.TELEMETRY_MSG.splitlines():
        if ln and not ln.startswith("#"):
            m = re.match(r"(\w+)(?:\[(\d+)\])? ", ln)
            total += size[m.group(1)] * int(m.group(2) or 1)
    assert total == tmsg.TELEMETRY_SIZE


def test_export_columns_and_console_columns_are_the_message_columns():
    from app.console.link import COLS
    from backend.recording.export import LOOP_TIME, telemetry_columns

    tick = random_tick(3)
    tm = tmsg.unpack_telemetry(tmsg.pack_telemetry(**tick))
    cols = telemetry_columns(tm)
    assert list(cols) == [LOOP_TIME if c == "t" else c for c in tmsg.COLUMNS]
    assert COLS == tmsg.COLUMNS
    row = tm.row()
    assert len(row) == len(COLS)
    for name, value in zip(COLS, row):
        expect = cols[LOOP_TIME if name == "t" else name]
        expect = float(tmsg.FIELD[name].choices.index(expect)) if name in ("mode", "estimator") else float(expect)
        assert value == expect, name
    assert cols["y_p"] == tick["y"][OUTPUT.index("p")] and cols["r_edot_c"] == tick["r"][REFERENCE.index("edot_c")]


def test_reference_schema_and_command_names_come_from_the_table():
    from backend.bus.schemas import JSON_SCHEMAS, LEASED

    assert list(JSON_SCHEMAS["Reference"]["properties"]) == list(REFERENCE.names) + list(LEASED)


@pytest.mark.parametrize("module", ["backend.control.synthesis", "backend.control.designs", "backend.control.controllers"])
def test_design_docstring_examples_hold(module):
    import importlib

    result = doctest.testmod(importlib.import_module(module))
    assert result.attempted > 0 and result.failed == 0
