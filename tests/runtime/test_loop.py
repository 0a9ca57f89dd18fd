"""The fixed-rate loop's schedule and the command safety rules, with a simulated clock."""

import math

import numpy as np
import pytest

from backend.errors import LabError

from backend.control.config import LabConfig
from backend.control.controllers import dead_zone, joystick_reference
from backend.control.signals import R_EC, R_EDOTC, R_LAMDOTC, R_PC, R_VD, R_VS
from backend.runtime.loop import RealtimeLoop
from backend.control.pipeline import Pipeline
from backend.control.safety import CommandState, SoftLimits, limit_reference
from plant.io.sim_plant import SimPlant
from plant.sim.simulator import SimConfig, Simulator


class FakeClock:
    """Time that moves only when the loop sleeps, plus a cost per tick; optional stalls."""

    def __init__(self, tick_cost: float = 1e-4, stalls: dict[int, float] | None = None) -> None:
        self.t, self.tick_cost, self.stalls = 100.0, tick_cost, stalls or {}

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


class Bus:
    def __init__(self) -> None:
        self.telemetry_count, self.status_msgs, self.health_msgs, self.events = 0, [], [], []

    def telemetry(self, payload: bytes) -> None:
        self.telemetry_count += 1

    def status(self, obj) -> None:
        self.status_msgs.append(obj)

    def health(self, obj) -> None:
        self.health_msgs.append(obj)

    def event(self, obj) -> None:
        self.events.append(obj)


@pytest.fixture
def loop_parts(rig, default_design):
    d = default_design
    clk = FakeClock()
    plant = SimPlant(rig, d.dt, SimConfig())
    loop = RealtimeLoop(plant, Pipeline(d), Bus(), d.dt, spin_s=0.0, clock=clk.clock, sleep=clk.sleep)
    original_tick = loop.tick
    ticks: list[float] = []

    def timed_tick(now: float) -> None:
        ticks.append(clk.t)
        original_tick(now)
        clk.t += clk.stalls.pop(len(ticks), clk.tick_cost)

    loop.tick = timed_tick
    return loop, clk, ticks


def test_deadlines_are_absolute_so_the_loop_does_not_drift(loop_parts):
    loop, clk, ticks = loop_parts
    loop.run(duration=2.0)
    starts = np.array(ticks) - ticks[0]
    np.testing.assert_allclose(starts, np.arange(len(starts)) * loop.dt, atol=1e-9)
    assert len(starts) == 1000 and loop.stats.overruns == 0


def test_an_overrun_skips_the_missed_deadlines(loop_parts):
    loop, clk, ticks = loop_parts
    clk.stalls = {100: 0.0105}            # tick 100 takes 10.5 ms: five periods and a bit
    sent = []
    loop.bus.telemetry = sent.append
    loop.run(duration=1.0)
    from backend.bus.telemetry import unpack_telemetry

    tms = [unpack_telemetry(b) for b in sent]
    # t is seq x dt in every message, so the skipped ticks are a gap in seq
    assert all(tm.t == pytest.approx(tm.seq * loop.dt, abs=1e-12) for tm in tms)
    seq_gaps = np.diff([tm.seq for tm in tms])
    assert sorted(set(seq_gaps.tolist())) == [1, 6] and list(seq_gaps).count(6) == 1
    starts = np.array(ticks) - ticks[0]
    gaps = np.diff(starts)
    assert loop.stats.overruns == 1
    assert np.max(gaps) == pytest.approx(0.012, abs=1e-9)      # resumes on the grid after the stall
    on_grid = np.abs(starts / loop.dt - np.round(starts / loop.dt))
    assert np.all(on_grid < 1e-6)


def test_zero_volts_at_start_and_stop_and_status_published(loop_parts):
    loop, clk, ticks = loop_parts
    writes = []
    write = loop.plant.write
    loop.plant.write = lambda v: (writes.append(np.array(v)), write(v))
    loop.pipe.arm()
    loop.commands.on_reference({"edot_c": 0.3}, now=0.0)
    loop.run(duration=0.4)
    assert np.all(writes[0] == 0) and np.all(writes[-1] == 0)
    assert any(np.any(w != 0) for w in writes)
    assert loop.bus.status_msgs[-1]["stopped"] is True
    assert loop.bus.health_msgs and loop.bus.telemetry_count == len(ticks)


def test_deadman_returns_the_reference_to_hover(rig):
    cfg = LabConfig()
    lim = SoftLimits.of(rig)
    cs = CommandState(deadman_s=0.5)
    cs.on_joystick(0.0, -0.8, True, now=10.0)
    r, dead = cs.reference(10.25, cfg, lim, e_now=0.0)     # a held stick lasts 0.3 s without refresh
    assert not dead and r[R_EDOTC] > 0.2
    r, dead = cs.reference(10.35, cfg, lim, e_now=0.0)
    assert not dead and np.all(r == 0)
    r, dead = cs.reference(10.6, cfg, lim, e_now=0.0)      # nothing at all for 0.5 s: the deadman
    assert dead and np.all(r == 0)


@pytest.mark.parametrize("mode,jx,jy,expect", [
    ("feedforward", 0.55, -0.55, {R_VD: 0.5, R_VS: 1.5}),       # the lab's gains 1 and -3
    ("pd", 1.0, -1.0, {R_LAMDOTC: 0.8, R_EC: 0.35}),
    ("lqr", -1.0, 1.0, {R_PC: -0.5, R_EDOTC: -0.4}),
    ("lqr_i", 0.05, 0.08, {}),                                   # inside the dead zone
])
def test_joystick_maps_like_the_labs_per_mode(mode, jx, jy, expect):
    cfg = LabConfig()
    r = joystick_reference(mode, jx, jy, cfg.joystick, cfg.feedforward)
    want = np.zeros(6)
    for i, v in expect.items():
        want[i] = v
    if mode == "pd":
        want[R_VS] = -3.0 * -1.0     # the elevation feed-forward entry too, used with pd.elevation = "joystick"
    np.testing.assert_allclose(r, want, atol=1e-12)


@pytest.mark.parametrize("v,width,out", [(0.1, 0.1, 0.0), (-0.05, 0.1, 0.0), (1.0, 0.1, 1.0), (-2.0, 0.1, -1.0),
                                          (0.55, 0.1, 0.5)])
def test_dead_zone_keeps_full_deflection(v, width, out):
    assert dead_zone(v, width) == pytest.approx(out)


def test_soft_limits_clip_every_reference(rig):
    lim = SoftLimits.of(rig)
    r = limit_reference(np.array([5.0, 5.0, 5.0, 9.0, 50.0, -50.0]), lim, e_now=0.0)
    assert r[R_PC] == pytest.approx(rig.pitch_limit - math.radians(5))
    assert r[R_EC] == pytest.approx(rig.e_max - math.radians(5))
    assert r[R_VS] == pytest.approx(2 * rig.v_max - rig.v_s_star) and r[R_VD] == pytest.approx(-rig.v_max)
    near_top = limit_reference(np.array([0, 0.3, 0, 0, 0, 0]), lim, e_now=lim.e_hi + 0.01)
    assert near_top[R_EDOTC] == 0.0                         # no climb near the top stop
    assert limit_reference(np.array([0, -0.3, 0, 0, 0, 0]), lim, e_now=lim.e_hi + 0.01)[R_EDOTC] < 0


class SlowLoop:
    """A loop end of the control pipe that holds its acknowledgements until told to release."""

    def __init__(self) -> None:
        self.held, self.ready = [], []

    def send(self, msg) -> None:
        self.held.append(("applied", msg[2], 7))

    def release(self) -> None:
        self.ready += self.held
        self.held = []

    def poll(self, timeout: float = 0.0) -> bool:
        return bool(self.ready)

    def recv(self):
        return self.ready.pop(0)


def test_service_follows_a_late_acknowledgement(default_design, monkeypatch):
    import backend.runtime.service as service

    monkeypatch.setattr(service, "APPLY_TIMEOUT_S", 0.05)
    pipe = SlowLoop()
    svc = service.ConfigService(default_design, pipe, None, lambda obj: None)
    with pytest.raises(LabError) as refused:
        svc.apply({"mode": "lqr"})
    assert refused.value.code == "timeout"
    pipe.release()                        # the loop applied "lqr" after all
    original_send = pipe.send

    def send_and_ack(msg) -> None:        # the next request is acknowledged at once
        original_send(msg)
        pipe.release()

    pipe.send = send_and_ack
    second = svc.apply({"estimator": "full"})
    assert second["ok"] and svc.design.config.mode == "lqr" and svc.design.config.estimator == "full"
    assert svc.version == 2


# --- stalls: latched, 0 V until Arm, counted honestly -------------------------------------
def _record_writes(loop):
    writes = []
    write = loop.plant.write
    loop.plant.write = lambda v: (writes.append((loop.clock(), tuple(v))), write(v))
    return writes


def test_a_wake_up_later_than_the_plant_timeout_latches_stalled_until_arm(loop_parts):
    from backend.control.faults import F_STALLED

    loop, clk, ticks = loop_parts
    writes = _record_writes(loop)
    loop.pipe.arm()
    loop.commands.on_reference({"edot_c": 0.3}, now=0.0)
    clk.stalls = {50: 2.0}                       # as SIGSTOP for 2 s after the 50th tick
    loop.run(duration=2.5)
    t_stall = ticks[49]
    after = [v for t, v in writes if t > t_stall]
    assert any(v != (0.0, 0.0) for t, v in writes if t <= t_stall)
    assert after and all(v == (0.0, 0.0) for v in after)
    assert loop.pipe.latched & F_STALLED and not loop.pipe.armed
    h = loop.health(2.5)
    assert h["stalls"] == 1 and h["max_stall_ms"] == pytest.approx(2000.0 - 2.0 + 0.1, abs=1.0)
    assert h["lateness_max_ms"] == pytest.approx(h["max_stall_ms"])     # the overrun's lateness counts
    assert any(e["event"] == "stalled" for e in loop.bus.events)
    loop.pipe.arm()                              # only an explicit Arm flies again
    loop.commands.on_reference({"edot_c": 0.3}, now=0.0)
    loop.tick(0.01)
    assert writes[-1][1] != (0.0, 0.0)


def test_a_stall_inside_a_tick_never_writes_that_ticks_volts(loop_parts):
    from backend.control.faults import F_STALLED

    loop, clk, ticks = loop_parts
    writes = _record_writes(loop)
    loop.pipe.arm()
    loop.commands.on_reference({"edot_c": 0.3}, now=0.0)
    read = loop.plant.read
    calls = [0]

    def read_then_freeze():
        calls[0] += 1
        if calls[0] == 40:
            clk.t += 0.5                         # frozen between reading and writing
        return read()

    loop.plant.read = read_then_freeze
    loop.run(duration=0.2)
    frozen_at = ticks[39]
    assert all(v == (0.0, 0.0) for t, v in writes if t > frozen_at)
    assert loop.pipe.latched & F_STALLED


def test_a_short_overrun_is_counted_but_does_not_latch(loop_parts):
    loop, clk, ticks = loop_parts
    loop.pipe.arm()
    clk.stalls = {100: 0.02}                     # 20 ms: an overrun, well inside the 50 ms timeout
    loop.run(duration=0.4)
    h = loop.health(0.4)
    assert loop.pipe.armed and h["overruns"] == 1 and h["stalls"] == 0
    assert h["max_stall_ms"] == pytest.approx(18.1, abs=0.2)


def test_the_loop_stops_at_zero_volts_when_its_configuration_service_is_gone(rig, default_design):
    """The service's end of the control pipe closed (the backend stopping, or killed): the loop stops,
    its last output 0 V, with a warning and no traceback, instead of raising EOFError."""
    import multiprocessing as mp

    d = default_design
    clk = FakeClock()
    service, mine = mp.Pipe()
    sent = []

    class Plant(SimPlant):
        def write(self, u):                      # every voltage the loop sends the plant
            sent.append(tuple(np.asarray(u, dtype=float)))
            return super().write(u)

    loop = RealtimeLoop(Plant(rig, d.dt, SimConfig()), Pipeline(d), Bus(), d.dt, spin_s=0.0, clock=clk.clock,
                        sleep=clk.sleep, control=mine)
    service.close()
    loop.run(duration=2.0)
    assert loop.stop_requested and loop.control is None
    assert loop.stats.ticks < 50 and sent and sent[-1] == (0.0, 0.0)


def test_skipped_ticks_move_the_simulated_rig_on_as_the_volts_held_would(rig, default_design):
    """A 0.3 s stall mid take-off, the loop at normal priority on a busy machine: the simulator
    integrates the skipped ticks with the volts last written, so the rig's state at the next tick
    is an independent simulator's after the same periods under those volts, and the sim's time
    is the loop's ``t``."""
    d = default_design
    clk = FakeClock()
    plant = SimPlant(rig, d.dt, SimConfig())
    loop = RealtimeLoop(plant, Pipeline(d), Bus(), d.dt, spin_s=0.0, clock=clk.clock, sleep=clk.sleep,
                        stall_s=None)                  # a simulated plant: no stall latch (process.py)
    before: dict[int, tuple[np.ndarray, np.ndarray, tuple[float, float]]] = {}
    write = plant.write

    def recorded(u):                                # the sim's full state as each write finds it
        before[loop.seq] = (plant.sim.state, plant.sim.motor_volts, (float(u[0]), float(u[1])))
        write(u)

    plant.write = recorded                          # type: ignore[method-assign]
    executed = [0]
    tick = loop.tick

    def stalling_tick(now: float) -> None:
        executed[0] += 1
        tick(now)
        clk.t += 0.3 if executed[0] == 500 else clk.tick_cost       # 1 s into the climb

    loop.tick = stalling_tick                       # type: ignore[method-assign]
    loop.pipe.arm()
    loop.submit("manoeuvre", b'{"name": "takeoff"}')
    loop.run(duration=4.0)
    seqs = sorted(k for k in before if k >= 0)
    gap = next(i for i in range(1, len(seqs)) if seqs[i] > seqs[i - 1] + 1)
    k0, k1 = seqs[gap - 1], seqs[gap]
    assert k1 - k0 >= 140                           # about 150 ticks skipped
    x0, m0, v0 = before[k0]
    assert abs(v0[0]) + abs(v0[1]) > 1.0            # flying: the volts held through the gap matter
    twin = Simulator(rig, d.dt, SimConfig())
    twin.reset(x0, m0)
    for _ in range(k1 - k0):                       # the tick k0's own period and the skipped ones
        twin.step(v0)
    x1 = before[k1][0]
    assert np.allclose(x1, twin.state, atol=1e-9), (x1, twin.state)
    frozen = Simulator(rig, d.dt, SimConfig())      # what a world frozen with its loop would show
    frozen.reset(x0, m0)
    frozen.step(v0)
    assert np.linalg.norm(x1 - frozen.state) > 0.01, "the skipped ticks were not integrated"
