"""``helilab backend --plant hil --hil-emulator`` over real processes: the HIL adapter on the emulated board.

The board lives inside the loop process, so stopping that process stops the board's emulation
too; once resumed, the emulated board has simulated the rig through the stop with its outputs at
0 V from the watchdog's expiry on, which shows in the elevation the loop then measures.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from backend.bus import keys
from backend.control.faults import F_NON_FINITE, F_PLANT_FAULT, F_STALLED
from plant.io.hil_emulator import FAULT_ENV
from plant.signals import VB, VF, Y_E, Y_P
from tests.labproc import Lab, wait_for

K = keys.RigKeys("default")
HOVER_TOL = math.radians(6.0)      # the take-off ends within 2 deg of e = 0; the hover then holds edot = 0


def loop_process(backend_pid: int) -> int:
    """The loop process among ``helilab backend``'s children (Linux /proc): the one spawned to
    run the loop, not multiprocessing's resource tracker."""
    pids = []
    for task in Path(f"/proc/{backend_pid}/task").iterdir():
        pids += [int(t) for t in (task / "children").read_text().split()]
    loops = [p for p in pids if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(loops) == 1, pids
    return loops[0]


def lab_with(env: dict[str, str]) -> Lab:
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        return Lab("hil", extra=("--hil-emulator",))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def latched(lab: Lab) -> set[str]:
    """The latched faults in the latest status (the deadman and saturation are not latched)."""
    return set(lab.client.status[-1]["faults"]) - {"deadman", "saturated"}


def take_off(lab: Lab, timeout: float = 60.0) -> None:
    """Arm, take off on LQR + I and wait for the take-off's end (hover at e = 0); a loaded machine
    can stall the loop and latch it meanwhile, so arm and take off again until one finishes."""
    c = lab.client
    deadline = time.monotonic() + timeout
    started = -1
    while time.monotonic() < deadline:
        if not (c.status and c.status[-1]["armed"] and not latched(lab)) or started < 0:
            c.put(K.arm, {})
            time.sleep(0.3)
            c.put(K.manoeuvre, {"name": "takeoff"})
            started = c.latest().seq
            time.sleep(0.3)
        if any(e.get("name") == "takeoff" and e.get("state") == "done" and e["seq"] > started
               for e in list(c.events)):
            return
        time.sleep(0.2)
    raise AssertionError(f"no take-off: events {list(c.events)[-8:]}, status {c.status[-1]}, "
                         f"health {list(c.health)[-1:]}")


def status_has(lab: Lab, *faults: str) -> bool:
    return bool(lab.client.status) and all(f in lab.client.status[-1]["faults"] for f in faults)


@pytest.fixture(scope="module")
def lab(bus_tier):
    lab = lab_with({})
    yield lab
    lab.close()


def test_lqr_i_flies_the_emulated_board_from_the_table_to_hover(lab):
    c = lab.client
    assert c.status[-1]["mode"] == "lqr_i"
    take_off(lab)
    time.sleep(1.0)
    tel = c.latest()
    assert abs(tel.y[Y_E]) < HOVER_TOL and abs(tel.y[Y_P]) < HOVER_TOL, tel.y
    assert 5.0 < tel.u[VF] + tel.u[VB] < 9.0           # hovering on its own volts
    assert not tel.flags & (F_NON_FINITE | F_STALLED | F_PLANT_FAULT)
    assert latched(lab) == set() and c.status[-1]["armed"]


def test_a_stopped_loop_process_lets_the_boards_watchdog_zero_the_motors(lab):
    c = lab.client
    if not (c.status[-1]["armed"] and abs(c.latest().y[Y_E]) < HOVER_TOL):
        take_off(lab)
    before = c.latest()
    pid = loop_process(lab.backend.pid)
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.6)
    finally:
        os.kill(pid, signal.SIGCONT)
    wait_for(lambda: status_has(lab, "plant_fault", "stalled"), 10, "plant_fault and stalled latched")
    wait_for(lambda: sum(t.seq > before.seq for _, t in list(c.telemetry)) > 50, 10, "ticks after the stop")
    ticks = [t for _, t in list(c.telemetry) if t.seq >= before.seq]
    first = next(i for i, t in enumerate(ticks) if t.flags & F_STALLED)    # the first tick after SIGCONT
    flying, after = ticks[first - 1], ticks[first:]
    # 0 V from 0.1 s after the last reload: the arm fell for the rest of the stop (>= 0.5 s at about
    # 0.6 rad/s^2 after the motors' lag); had the board kept its volts it would still hover
    assert flying.u[VF] + flying.u[VB] > 5.0
    # (the first tick keeps its last measurement: its read raised the fault; five ticks of 10 ms at
    # 0 V after the stop add less than 1e-4 rad)
    assert flying.y[Y_E] - after[5].y[Y_E] > 0.03, (flying.y, after[5].y)
    assert all(t.u[VF] == t.u[VB] == 0.0 for t in after)
    wait_for(lambda: any(t.seq > after[-1].seq + 250 for _, t in list(c.telemetry)), 10, "the loop flying on")
    c.put(K.arm, {})                                  # Arm clears the latch and the board's watchdog
    wait_for(lambda: latched(lab) == set() and c.status[-1]["armed"], 10, "re-armed")
    wait_for(lambda: c.latest().u[VF] + c.latest().u[VB] > 1.0, 10, "volts on the board again")


def test_the_board_reported_its_watchdog(lab):
    """The emulated board's own log: its outputs went to 0 V 100 ms after the last reload."""
    out = lab.close()["backend"]
    lab.close = lambda: {}                            # the fixture's close is done
    assert "watchdog expired 100 ms after its last reload; analog outputs now [0.0, 0.0] V" in out, out[-2000:]
    assert "Traceback" not in out


def test_a_hil_error_on_read_is_zero_volts_a_latched_fault_and_a_clear_message(bus_tier):
    lab = lab_with({FAULT_ENV: "read_error@8"})
    try:
        c = lab.client
        c.put(K.arm, {})
        wait_for(lambda: status_has(lab, "plant_fault"), 30, "plant_fault latched")
        assert "the board's encoder read failed" in c.status[-1]["last_error"]
        assert "did not respond" in c.status[-1]["last_error"]
        seq = c.latest().seq
        wait_for(lambda: c.latest().seq > seq + 250, 10, "the loop ticking on")   # paced, alive
        c.put(K.arm, {})                              # the board still fails: the fault latches again
        time.sleep(0.5)
        assert status_has(lab, "plant_fault")
        assert all(t.u[VF] == t.u[VB] == 0.0 for _, t in list(c.telemetry)[-200:])
    finally:
        out = lab.close()["backend"]
    assert "Traceback" not in out


def test_without_the_sdk_plant_hil_says_what_to_install_and_exits_2(monkeypatch, capsys):
    from backend.cli.main import main

    monkeypatch.setitem(sys.modules, "quanser", None)            # as if Quanser's SDK were not installed
    monkeypatch.setitem(sys.modules, "quanser.hardware", None)
    assert main(["backend", "--plant", "hil"]) == 2
    said = capsys.readouterr().err
    assert "Quanser's SDK for Python" in said and "--hil-emulator" in said
    assert main(["backend", "--hil-emulator"]) == 2              # the emulator emulates the HIL plant only
    assert "use it with --plant hil" in capsys.readouterr().err
