"""The Quanser HIL adapter on the emulated board, in virtual time: flight, pacing, watchdog, errors."""

from __future__ import annotations

import array
import math
import sys
from dataclasses import replace

import numpy as np
import pytest

from backend.control.config import load_config
from backend.control.designs import design_lab
from backend.control.faults import F_PLANT_FAULT, F_STALLED
from backend.control.pipeline import Pipeline
from backend.runtime.loop import RealtimeLoop
from plant.io import hil_emulator as emu
from plant.io.factory import make_plant
from plant.io.interface import PlantTimeout
from plant.io.quanser_hil import QuanserHIL, SdkMissing
from plant.params import HilSpec, RigFileError, params_from_dict
from plant.signals import E, EDOT, P
from plant.sim.simulator import SimConfig


class VClock:
    """Virtual time shared by the board and the loop: it moves only when someone sleeps."""

    def __init__(self) -> None:
        self.t = 1000.0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


class Bus:
    def __init__(self, on_telemetry=None) -> None:
        self.seq, self.events, self.status_msgs, self.on_telemetry = 0, [], [], on_telemetry

    def telemetry(self, payload: bytes) -> None:
        self.seq += 1
        if self.on_telemetry:
            self.on_telemetry(self.seq)

    def status(self, obj) -> None:
        self.status_msgs.append(obj)

    def health(self, obj) -> None:
        pass

    def event(self, obj) -> None:
        self.events.append(obj)


def rig_and_board(rig, clk: VClock, config: SimConfig = SimConfig()):
    hw = emu.emulated_hardware(rig, config, clock=clk.now, sleep=clk.sleep)
    return hw, hw.board


@pytest.fixture
def flight(rig):
    """A loop on the adapter on an emulated board (LQR + I), armed and taking off; its parts."""
    clk = VClock()
    hw, board = rig_and_board(rig, clk)
    design = design_lab(rig, load_config())
    plant = QuanserHIL(rig, design.dt, hw, clock=clk.now, sleep=clk.sleep)
    hooks: dict[int, callable] = {}
    bus = Bus(lambda seq: hooks.pop(seq, lambda: None)())
    loop = RealtimeLoop(plant, Pipeline(design), bus, design.dt, spin_s=0.0, clock=clk.now, sleep=clk.sleep,
                        stall_s=0.05)
    loop.submit("arm", b"{}")
    loop.submit("manoeuvre", b'{"name": "takeoff"}')
    return loop, plant, board, clk, hooks


def test_lqr_i_flies_from_the_table_to_hover_through_the_adapter(flight, rig):
    loop, plant, board, clk, _ = flight
    t0 = clk.t
    loop.run(duration=8.0)
    x = board.sim.state
    done = [e for e in loop.bus.events if e.get("name") == "takeoff" and e["state"] == "done"]
    assert done, loop.bus.events                            # climbed from the table to e = 0 and held it
    # then the deadman's hover (LQR + I: p = 0, edot = 0) holds it there
    assert abs(x[E]) < math.radians(5.0) and abs(x[EDOT]) < 0.02 and abs(x[P]) < math.radians(2.0), x
    assert loop.pipe.latched == 0 and loop.stats.overruns == 0
    # paced by the board: 8 s of its samples took 8 s of (virtual) time, one tick per sample
    assert loop.stats.ticks == pytest.approx(4000, abs=2) and clk.t - t0 == pytest.approx(8.0, abs=0.01)
    assert board.tasks == {} and not board.is_open          # deactivated and closed at the end
    assert board.outputs[0] == board.outputs[1] == 0.0


def test_samples_a_late_tick_missed_are_overruns_and_the_newest_is_used(flight):
    loop, plant, board, clk, hooks = flight
    hooks[1000] = lambda: clk.sleep(0.0101)      # one tick costs five periods and a bit
    loop.run(duration=3.0)
    # the board took five samples meanwhile: the next tick uses the newest, four are missed
    assert loop.stats.overruns == 4 and plant.missed == 4
    assert loop.stats.ticks + loop.stats.overruns == pytest.approx(1500, abs=2)
    assert loop.pipe.latched == 0                 # 10 ms is no stall


def test_a_stalled_loop_lets_the_watchdog_zero_the_board_and_arm_clears_it(flight, rig):
    loop, plant, board, clk, hooks = flight
    seen: dict[str, float] = {}

    def stall() -> None:
        seen["reload"], seen["volts"] = board.last_reload, sum(board.motor_volts())
        clk.sleep(0.3)

    hooks[3000] = stall
    hooks[3100] = lambda: seen.update(latched=loop.pipe.latched, out=tuple(board.outputs[:2]))
    hooks[3300] = lambda: loop.submit("arm", b"{}")
    hooks[3301] = lambda: seen.update(after_arm=board.expired)
    loop.run(duration=8.0)
    assert seen["volts"] > 5.0 and seen["out"] == (0.0, 0.0)   # it was flying; the board holds 0 V
    assert board.expired_at - seen["reload"] == pytest.approx(0.1, abs=1e-9)   # 0 V at 0.1 s, exactly
    # one stall (its tick latches twice), then back on the board's clock
    assert {e["seq"] for e in loop.bus.events if e["event"] == "stalled"} == {3000}
    assert seen["latched"] & F_PLANT_FAULT and seen["latched"] & F_STALLED
    assert seen["after_arm"] is False and not board.expired        # Arm cleared the board's watchdog
    assert loop.pipe.latched == 0 and loop.pipe.armed


def test_watchdog_expiry_latches_plant_fault_and_the_board_stays_at_zero_until_arm(flight):
    loop, plant, board, clk, hooks = flight
    seen: list[tuple[int, tuple[float, float], bool]] = []
    hooks[2000] = lambda: clk.sleep(0.15)
    for seq in (2100, 2400):
        hooks[seq] = lambda: seen.append((loop.pipe.latched, tuple(board.outputs[:2]), board.expired))
    loop.run(duration=5.0)
    for latched, out, expired in seen:
        assert latched & F_PLANT_FAULT and latched & F_STALLED and out == (0.0, 0.0) and expired


def test_a_hil_error_on_read_is_zero_volts_a_latched_fault_and_the_sdk_message(flight):
    loop, plant, board, clk, hooks = flight
    state: dict[str, object] = {}
    hooks[2500] = lambda: state.update(volts=sum(board.motor_volts())) or board.fail_reads()
    hooks[2600] = lambda: state.update(latched=loop.pipe.latched, out=tuple(board.outputs[:2]), t=clk.t)
    loop.run(duration=6.0)
    assert state["volts"] > 5.0
    assert state["latched"] & F_PLANT_FAULT and state["out"] == (0.0, 0.0)
    assert "did not respond" in loop.last_error and "encoder read failed" in loop.last_error
    # a dead board still paces the loop: no spinning
    assert loop.stats.ticks + loop.stats.overruns == pytest.approx(3000, abs=3)


def test_counts_that_jump_impossibly_are_a_fault(flight):
    loop, plant, board, clk, hooks = flight
    state: dict[str, int] = {}
    hooks[2500] = lambda: board.jump_counts(rig_channel(board, 1), 300)
    hooks[2510] = lambda: state.update(latched=loop.pipe.latched)
    loop.run(duration=6.0)
    assert state["latched"] & F_PLANT_FAULT
    assert "jumped" in loop.last_error and plant.drops.snapshot()["hil/encoders"] >= 2


def rig_channel(board, joint: int) -> int:
    return board.params.hil.encoder_channels[joint]


def test_the_lifecycle_is_safe_to_repeat_and_leaves_zero_volts(rig):
    clk = VClock()
    hw, board = rig_and_board(rig, clk)
    plant = QuanserHIL(rig, 0.002, hw, clock=clk.now, sleep=clk.sleep)
    for _ in range(2):
        plant.configure()
        plant.configure()
        plant.activate()
        plant.activate()
        assert len(board.tasks) == 1 and board.watchdog_timeout == pytest.approx(0.1)
        y = plant.read()
        np.testing.assert_allclose(y, [0.0, -rig.e_off, 0.0], atol=2e-3)   # zeroed resting on the table
        plant.write((3.0, -2.0))
        assert board.outputs[:2] == [3.0, -2.0]
        plant.deactivate()
        plant.deactivate()
        assert board.outputs[:2] == [0.0, 0.0] and board.tasks == {} and board.watchdog_timeout is None
        plant.cleanup()
        plant.cleanup()
        assert not board.is_open


def test_volts_are_clamped_and_non_finite_is_zero_and_the_gain_divides(rig):
    clk = VClock()
    gained = replace(rig, hil=replace(rig.hil, amplifier_gain=2.0))
    hw, board = rig_and_board(gained, clk)
    plant = QuanserHIL(gained, 0.002, hw, clock=clk.now, sleep=clk.sleep)
    plant.configure()
    plant.activate()
    for volts, dac in [((4.0, -1.0), [2.0, -0.5]), ((99.0, -99.0), [2.5, -2.5]), ((math.nan, math.inf), [0, 0])]:
        plant.write(volts)
        assert board.outputs[:2] == dac
    assert board.motor_volts() == (0.0, 0.0)
    plant.cleanup()


def test_the_emulator_checks_buffers_and_names_its_errors(rig):
    hw, board = rig_and_board(rig, VClock())
    card = hw.HIL()
    with pytest.raises(hw.HILError) as exc:
        card.open("q8_usb", "7")
    assert "not name a board" in exc.value.get_error_message()
    card.open("q8_usb", "0")
    with pytest.raises(hw.HILError) as exc:
        card.write_analog(array.array("i", [0, 1]), 2, array.array("f", [0.0, 0.0]))
    assert exc.value.error_code == emu.QERR_INVALID_BUFFER
    with pytest.raises(hw.HILError):
        card.write_analog(array.array("i", [0, 1]), 3, array.array("d", [0.0, 0.0]))
    with pytest.raises(hw.HILError) as exc:
        card.set_encoder_counts(array.array("i", [9]), 1, array.array("i", [0]))
    assert exc.value.error_code == emu.QERR_INVALID_CHANNEL
    card.write_analog(np.array([0, 1], dtype=np.int32), 2, np.array([1.0, 2.0]))   # numpy buffers as well
    assert board.outputs[:2] == [1.0, 2.0]
    task = card.task_create_encoder_reader(4, array.array("i", [0, 1, 2]), 3)
    with pytest.raises(hw.HILError) as exc:
        card.task_read_encoder(task, 1, array.array("i", [0] * 3))
    assert exc.value.error_code == emu.QERR_TASK_NOT_STARTED
    card.task_start(task, hw.Clock.HARDWARE_CLOCK_0, 500.0, hw.HIL.INFINITE)
    board.clock, board.sleep = (lambda: 1000.1), board.sleep          # 50 samples later, unread
    with pytest.raises(hw.HILError) as exc:
        card.task_read_encoder(task, 1, array.array("i", [0] * 3))
    assert exc.value.error_code == emu.QERR_BUFFER_OVERFLOW and "lost" in exc.value.get_error_message()
    counts = array.array("i", [0] * 12)
    assert card.task_read_encoder(task, 4, counts) == 4              # the newest four are kept
    card.close()


@pytest.mark.parametrize("spec", ["read_error", "count_jump@-1", "read_error@nan", "melt@1", "read_error@1e9"])
def test_the_emulators_fault_variable_is_checked(rig, monkeypatch, spec):
    monkeypatch.setenv(emu.FAULT_ENV, spec)
    with pytest.raises(ValueError, match=emu.FAULT_ENV):
        emu.emulated_hardware(rig)


@pytest.mark.parametrize("table,message", [
    ({"board_type": "Q8 USB"}, "board_type"),
    ({"board_id": ""}, "board_id"),
    ({"encoder_channels": [0, 1, 1]}, "encoder_channels"),
    ({"encoder_channels": [0, 1]}, "encoder_channels"),
    ({"analog_channels": [0, 64]}, "analog_channels"),
    ({"analog_channels": ["0", "1"]}, "analog_channels"),
    ({"amplifier_gain": float("nan")}, "amplifier_gain"),
    ({"watchdog_s": 5.0}, "watchdog_s"),
    ({"dac_limit": "10"}, "dac_limit"),
    ({"watchdog": 0.1}, "unknown"),
])
def test_the_hil_table_is_validated(table, message):
    with pytest.raises(RigFileError, match=message):
        params_from_dict({"hil": table})


def test_the_hil_table_is_read():
    p = params_from_dict({"hil": {"board_id": "1", "analog_channels": [2, 3], "amplifier_gain": 3}})
    assert p.hil == HilSpec(board_id="1", analog_channels=(2, 3), amplifier_gain=3.0)


def test_without_the_sdk_the_hil_plant_says_what_to_install(rig, monkeypatch):
    monkeypatch.setitem(sys.modules, "quanser.hardware", None)      # import fails as if not installed
    with pytest.raises(SdkMissing, match="Quanser's SDK"):
        make_plant("hil", rig, 0.002)
    plant = make_plant("hil-emulator", rig, 0.002)                  # the emulator never needs it
    assert plant.paced and plant.realtime


def test_a_read_descheduled_after_its_sample_leaves_no_backlog(rig):
    """A read that returns 30 ms after its sample came in (the process descheduled inside the call)
    must not leave the adapter a constant 15 samples behind the board."""
    clk = VClock()
    calls = {"n": 0}

    def sleep(s: float) -> None:
        calls["n"] += 1
        clk.sleep(s + (0.03 if calls["n"] == 100 else 0.0))

    hw = emu.emulated_hardware(rig, SimConfig(), clock=clk.now, sleep=sleep)
    plant = QuanserHIL(rig, 0.002, hw, clock=clk.now, sleep=clk.sleep)
    plant.configure()
    plant.activate()
    for _ in range(300):
        plant.read()
        plant.write((0.0, 0.0))
        clk.sleep(1.9e-3)                                  # a loaded machine: ticks cost nearly a period
    task = next(iter(hw.board.tasks.values()))
    assert len(task.buffer) <= 1 and task.produced - plant.samples <= 1
    assert plant.missed >= 10                              # the samples it skipped to catch up
    plant.cleanup()


def test_a_board_that_stops_sampling_still_paces_the_loop(rig):
    """A task restart that failed leaves no task: reads time out, one period apart, never spinning."""
    clk = VClock()
    hw, board = rig_and_board(rig, clk)
    plant = QuanserHIL(rig, 0.002, hw, clock=clk.now, sleep=clk.sleep)
    plant.configure()
    plant.activate()
    plant.read()
    plant.task = None
    t0 = clk.t
    for _ in range(10):
        with pytest.raises(PlantTimeout, match="not sampling"):
            plant.read()
    assert clk.t - t0 == pytest.approx(0.02)
    plant.cleanup()
