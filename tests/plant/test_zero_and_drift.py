"""Zeroing the encoders (simulated plant, HIL adapter, the loop's between-ticks request) and a
paced loop whose board clock runs slow against the host's: its lateness follows the board."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.config import load_config
from backend.control.designs import design_lab
from backend.control.faults import F_STALLED
from backend.control.pipeline import Pipeline
from backend.runtime.loop import RealtimeLoop
from plant.encoders import resolutions
from plant.io import hil_emulator as emu
from plant.io.quanser_hil import QuanserHIL
from plant.io.sim_plant import SimPlant
from plant.signals import E, LAMDOT, Y_E, Y_LAM, Y_P
from plant.sim.simulator import SimConfig
from tests.plant.test_hil import Bus, VClock


def rest_reading(rig) -> np.ndarray:
    y = np.zeros(3)
    y[Y_P], y[Y_E] = rig.p_off, -rig.e_off
    return y


def off_the_table(rig) -> np.ndarray:
    """The arm a little above the table and turning: it falls and the travel moves on a while."""
    x = np.zeros(6)
    x[E], x[LAMDOT] = rig.e_min + 0.05, 0.8
    return x


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_the_simulated_plant_reads_the_rest_pose_once_zeroed(rig, noise):
    plant = SimPlant(rig, 0.002, SimConfig(noise_std=(noise,) * 3, seed=2))
    plant.sim.reset(off_the_table(rig))
    for _ in range(1500):
        plant.write((0.0, 0.0))
    moved = plant.read()
    assert abs(moved[Y_LAM]) > 0.05 and moved[Y_E] == pytest.approx(rig.e_min, abs=3 * resolutions(rig)[1] + 4 * noise)
    plant.zero_encoders()
    ys = np.array([plant.read() for _ in range(200) if plant.write((0.0, 0.0)) is None])
    res = resolutions(rig)
    assert np.all(np.abs(ys.mean(axis=0) - rest_reading(rig)) <= res + 4 * noise / math.sqrt(len(ys)) + 1e-12)
    # whole counts were taken off: the readings stay on the encoder's grid
    assert np.allclose(np.round((ys[:, Y_LAM]) / res[Y_LAM]) * res[Y_LAM], ys[:, Y_LAM]) or noise > 0


def test_the_hil_adapter_zeroes_the_boards_counters_between_reads(rig):
    clk = VClock()
    hw = emu.emulated_hardware(rig, SimConfig(), clock=clk.now, sleep=clk.sleep)
    board = hw.board
    board.sim.reset(off_the_table(rig))        # powered up off the table: zeroed in the wrong place
    plant = QuanserHIL(rig, 0.002, hw, clock=clk.now, sleep=clk.sleep)
    plant.configure()
    plant.activate()
    for _ in range(1500):
        y = plant.read()
        plant.write((0.0, 0.0))
    assert y[Y_E] < -rig.e_off - 0.04 and abs(y[Y_LAM]) > 0.05     # the wrong zero shows at rest
    plant.zero_encoders()
    assert len(board.tasks) == 1                                   # the task was restarted, not doubled
    for _ in range(100):
        y = plant.read()
        plant.write((0.0, 0.0))
        np.testing.assert_allclose(y, rest_reading(rig), atol=1e-9)
    assert plant.drops.snapshot() == {}                            # the new zero was no jump
    plant.cleanup()


class Pipe:
    """The service's end of the loop's control connection, in one process."""

    def __init__(self) -> None:
        self.inbox: list = []
        self.outbox: list = []

    def poll(self, timeout: float = 0.0) -> bool:
        return bool(self.inbox)

    def recv(self):
        return self.inbox.pop(0)

    def send(self, msg) -> None:
        self.outbox.append(msg)


@pytest.mark.parametrize("armed", [False, True])
def test_the_loop_zeroes_between_ticks_only_while_disarmed(rig, armed):
    design = design_lab(rig, load_config())
    plant = SimPlant(rig, design.dt)
    plant.sim.reset(off_the_table(rig))
    bus, ctl = Bus(), Pipe()
    clk = VClock()
    loop = RealtimeLoop(plant, Pipeline(design), bus, design.dt, spin_s=0.0, clock=clk.now, sleep=clk.sleep,
                        control=ctl, stall_s=None)
    loop.run(duration=2.0)
    if armed:
        loop.pipe.arm()
    ctl.inbox.append(("zero", 7))
    loop.run(duration=0.2)
    kind, req, _ = ctl.outbox[-1]
    assert req == 7 and kind == ("refused" if armed else "zeroed")
    zeroed = not armed
    assert np.allclose(loop.y, rest_reading(rig), atol=1e-9) == zeroed
    assert any(e["event"] == "encoders_zeroed" for e in bus.events) == zeroed
    if zeroed:                                                    # the estimate starts from the new reading
        assert loop.pipe.xhat[E] == pytest.approx(-rig.e_off, abs=1e-3)


@pytest.mark.parametrize("slow", [0.0, 0.02])
def test_a_board_clock_slower_than_the_hosts_never_drifts_into_a_stall(rig, slow):
    """The board samples every dt of its own clock (here 2 % slow): the loop's lateness comes from the
    board's samples, so 6 s without a late tick stay without a stall (t0 + k dt would be 120 ms off)."""
    clk = VClock()
    t_start = clk.t
    board_clock = lambda: t_start + (clk.t - t_start) * (1.0 - slow)            # noqa: E731
    board_sleep = lambda s: clk.sleep(s / (1.0 - slow))                         # noqa: E731
    hw = emu.emulated_hardware(rig, SimConfig(), clock=board_clock, sleep=board_sleep)
    design = design_lab(rig, load_config())
    plant = QuanserHIL(rig, design.dt, hw, clock=clk.now, sleep=clk.sleep)
    loop = RealtimeLoop(plant, Pipeline(design), Bus(), design.dt, spin_s=0.0, clock=clk.now, sleep=clk.sleep,
                        stall_s=0.05)
    loop.run(duration=6.0)
    assert loop.stats.stalls == 0 and not loop.pipe.latched & F_STALLED
    assert loop.stats.overruns == 0 and loop.stats.max_stall < design.dt
    assert clk.t - t_start == pytest.approx(6.0 / (1.0 - slow), rel=1e-3)    # it followed the board's pace
