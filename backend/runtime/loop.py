"""The fixed-rate loop: read plant -> estimate -> control -> safety -> write volts -> publish.

Deadlines are absolute (tick k is due at t0 + k dt), so the loop does not drift; it sleeps to
``spin_s`` before each deadline and spins the rest (simulated rigs may skip the spin). A tick
that starts more than one period late is an overrun: the missed deadlines are skipped, never
run in a burst. The loop measures itself (period, lateness p50/p99/max, overruns, tick cost)
and publishes that as health.

Commands arrive parsed through :meth:`RealtimeLoop.accept`: in the loop process from its
command source (the service's ring, :mod:`backend.runtime.link`: first the kill count, then at
most :data:`COMMANDS_PER_TICK` records a tick), in tests also through :meth:`~RealtimeLoop.submit`,
which parses with bounds first; neither raises, and the loop's drain survives anything a command
does (counted, rejected, flying on). Rejections are counted per
command and published as at most one ``rejected`` event per command every 100 ms, with a
count. New designs arrive on ``control`` (a multiprocessing connection from the configuration
service) and are swapped in between two ticks.

On a plant that moves in real time (a bridge, hardware), a wake-up later than ``stall_s`` (the
plant's timeout: a stall, SIGSTOP, a suspend) latches ``stalled`` and writes 0 V at once; so
does a tick that finds itself that late before writing. Before the first tick after skipped
ones the plant is told how many it missed (``Plant.elapse``): the lockstep simulator integrates
them with the volts last written, as a real rig moves on, so its time is the loop's ``t``; a
stall there latches nothing (a simulated rig hurts nobody) and shows in the statistics.
Overrun wake-ups enter the lateness statistics, and ``max_stall_ms`` is the worst since start.
"""

from __future__ import annotations

import collections
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from backend.bus.commands import MAX_COMMAND_BYTES, Command, LeaseCheck, Rejected, parse_command
from backend.bus.telemetry import pack_telemetry
from backend.control.faults import (F_DEADMAN, F_KILLED, F_PLANT_FAULT, F_PLANT_TIMEOUT, F_STALLED,
                                    fault_names)
from backend.bus.messages import MessageError
from backend.control.manoeuvres import ManoeuvreError, Manoeuvres
from backend.control.pipeline import ZERO, Pipeline
from backend.control.safety import CommandState, SoftLimits
from backend.control.signals import REFERENCE
from plant.encoders import PlantFault
from plant.io.drops import DropCounter
from plant.io.interface import Plant, PlantTimeout
from plant.signals import E, EDOT, LAM, LAMDOT, P, PDOT, Y_E, Y_LAM, Y_P

log = logging.getLogger(__name__)
STATUS_EVERY_S = 0.1
HEALTH_EVERY_S = 1.0
REJECTED_EVERY_S = 0.1       # at most one rejected event per command this often
MAX_INBOX = 4096             # commands waiting for the next tick; beyond it they are dropped
COMMANDS_PER_TICK = 32       # commands taken from the bus's queue each tick, at most
REFERENCE_RANGES = {sig.name: (sig.lo, sig.hi) for sig in REFERENCE}
REST_BAND = np.radians(3.0)      # "at rest on the table": elevation within this of the table stop ...
REST_RATE = np.radians(3.0)      # ... and every rate (pitch, elevation, travel) below this [rad/s]


class EpochCheck:
    """The lease as the loop process sees it: the epoch in force, read from the service's
    shared memory (the service checked each command's key against it before passing it on)."""

    def __init__(self, epoch: Callable[[], int]) -> None:
        self._epoch = epoch

    def refusal(self, epoch: Any, key: Any = None) -> str:
        cur = self._epoch()
        if cur < 0:
            return "no lease was heard yet"
        if epoch != cur:
            return f"it carries epoch {str(epoch)[:20]}, the rig's lease is {cur}"
        return ""


class LoopBus(Protocol):
    """What the loop publishes; the loop process's is the out ring (:class:`backend.runtime.link.RingBus`)."""

    def telemetry(self, payload: bytes) -> None: ...
    def status(self, obj: dict[str, Any]) -> None: ...
    def health(self, obj: dict[str, Any]) -> None: ...
    def event(self, obj: dict[str, Any]) -> None: ...


@dataclass
class LoopStats:
    """Ring buffers of the last ``window`` ticks: lateness and cost [s]."""

    window: int
    lateness: np.ndarray = field(init=False)
    cost: np.ndarray = field(init=False)
    n: int = 0
    overruns: int = 0
    ticks: int = 0
    stalls: int = 0
    max_stall: float = 0.0       # worst lateness since start [s]

    def __post_init__(self) -> None:
        self.lateness = np.zeros(self.window)
        self.cost = np.zeros(self.window)

    def add(self, lateness: float, cost: float, executed: bool = True) -> None:
        """One wake-up: its lateness [s] and cost [s]; an overrun (not executed) counts too."""
        i = self.n % self.window
        self.lateness[i], self.cost[i] = lateness, cost
        self.n += 1
        self.max_stall = max(self.max_stall, lateness)
        if executed:
            self.ticks += 1
        else:
            self.overruns += 1

    def summary(self, dt: float, elapsed: float) -> dict[str, float]:
        k = min(self.n, self.window)
        lat, cost = self.lateness[:k] * 1e3, self.cost[:k] * 1e3
        pct = (lambda a, q: float(np.percentile(a, q)) if k else 0.0)  # noqa: E731
        return {"period_ms": dt * 1e3, "rate_hz": self.ticks / elapsed if elapsed > 0 else 0.0,
                "lateness_p50_ms": pct(lat, 50), "lateness_p99_ms": pct(lat, 99),
                "lateness_max_ms": float(lat.max()) if k else 0.0,
                "cost_p50_ms": pct(cost, 50), "cost_p99_ms": pct(cost, 99),
                "overruns": self.overruns, "ticks": self.ticks, "stalls": self.stalls,
                "max_stall_ms": self.max_stall * 1e3}


class RealtimeLoop:
    """Flies ``pipeline`` on ``plant`` at ``1/dt`` with the operator's commands.

    ``stall_s`` [s] is the lateness beyond which a wake-up latches ``stalled`` (the plant's
    timeout: the bridge's own watchdog may already have zeroed the motors); None for a plant
    that is frozen with the loop (the lockstep simulator), which a stall cannot hurt.
    """

    def __init__(self, plant: Plant, pipeline: Pipeline, bus: LoopBus, dt: float,
                 commands: CommandState | None = None, spin_s: float = 0.0008,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, control: Any = None,
                 stall_s: float | None = 0.05) -> None:
        self.plant, self.pipe, self.bus, self.dt = plant, pipeline, bus, dt
        self.commands = commands or CommandState()
        self.inbox: collections.deque[Command | Rejected | tuple[Rejected, int]] = collections.deque()
        self.spin_s, self.clock, self.sleep, self.control = spin_s, clock, sleep, control
        self.stall_s = stall_s if stall_s is not None else float("inf")
        self.limits = SoftLimits.of(plant.params)
        self.limits_params = plant.params
        self._reset_estimate = False             # the encoders were zeroed: start the estimate from the next reading
        self.stats = LoopStats(window=max(1, int(round(5.0 / dt))))
        self.drops = DropCounter(log)            # command payloads that did not decode, by key
        self.rejected: dict[str, int] = {}       # rejected commands by kind, since start
        self._pending: dict[str, tuple[int, str, str]] = {}   # kind -> (count, last error, code) unpublished
        # the lease the rig obeys (helilab access): None where leases are not enforced; every
        # command but kill must then carry the current lease's epoch and key (its subscriber
        # makes the key once per epoch: the tick only compares). In the loop process the
        # service checked the key: the loop compares the epoch (:class:`EpochCheck`)
        self.lease: LeaseCheck | EpochCheck | None = None
        self._last_rejected_event: dict[str, float] = {}
        self.seq = 0
        self.stop_requested = False
        self.kill_requested = False              # set by the bus thread too: a kill is never dropped
        self.y = np.zeros(3)
        self.r = np.zeros(6)
        self.deadman = True
        self.last_error = ""
        self._deadline: float | None = None      # clock time the current tick was due (run sets it)
        self.manoeuvres = Manoeuvres(plant.params)
        # where commands come from, if they queue somewhere (the service's ring): called with
        # (accept, budget) each tick; it hands at most ``budget`` to :meth:`accept`
        self.command_source: Callable[[Callable[..., None], int], None] | None = None

    # --- commands ---------------------------------------------------------------------
    def submit(self, kind: str, payload: bytes | None, source: str = "", key: str = "", size: int = 0) -> None:
        """Parse a command and queue it (any thread; bounded work, never raises).

        ``payload`` None: a payload of ``size`` bytes too large to be read at all. The loop
        process never calls it: its service parses (:mod:`backend.runtime.intake`).
        """
        if payload is None:
            cmd: Command | Rejected = Rejected(kind[:40], f"{kind[:40]}: payload of {size} bytes exceeds "
                                               f"{MAX_COMMAND_BYTES}")
        else:
            cmd = parse_command(kind, payload, REFERENCE_RANGES, source)
        self.accept(cmd, key or f"cmd/{kind[:40]}")

    def accept(self, cmd: Command | Rejected, key: str = "", count: int = 1) -> None:
        """Queue a parsed command, or count ``count`` rejections of it on ``key`` (never raises)."""
        if isinstance(cmd, Rejected):
            self.drops.add(key or f"cmd/{cmd.kind}", cmd.error, count)
        elif cmd.kind == "kill":
            self.kill_requested = True
        if len(self.inbox) < MAX_INBOX or (isinstance(cmd, Command) and cmd.kind == "kill"):
            self.inbox.append(cmd if count == 1 or isinstance(cmd, Command) else (cmd, count))
        else:
            self.drops.drop(key or f"cmd/{cmd.kind}", "inbox full")

    def _drain(self, now: float) -> None:
        if self.command_source is not None:
            try:
                self.command_source(self.accept, COMMANDS_PER_TICK)
            except Exception as exc:     # the bus failing to hand over commands: counted, flying on
                self._reject("bus", f"commands: {type(exc).__name__}: {str(exc)[:120]}")
        if self.kill_requested:
            self.kill_requested = False
            self._apply_kill()
        while self.inbox:
            cmd = self.inbox.popleft()
            try:
                if isinstance(cmd, tuple):           # rejections that arrived counted
                    self._reject(cmd[0].kind, cmd[0].error, cmd[0].code, cmd[1])
                    continue
                self._apply(cmd, now)
            except Exception as exc:   # whatever a command does, the loop flies on
                self._reject(cmd.kind, f"{cmd.kind}: {type(exc).__name__}: {str(exc)[:120]}")
        self._publish_rejections(now)

    def _apply(self, cmd: Command | Rejected, now: float) -> None:
        if isinstance(cmd, Rejected):
            self._reject(cmd.kind, cmd.error, cmd.code)
        elif self.lease is not None and cmd.kind != "kill" and (why := self.lease.refusal(cmd.epoch, cmd.lease)):
            # stopping is always allowed; everything else only to the lease's holder
            self._reject(cmd.kind, f"{cmd.kind}: no_lease: only the holder of the rig's lease may send it: {why}",
                         "no_lease")
        elif cmd.kind == "joystick":
            self.commands.on_joystick(cmd.x, cmd.y, cmd.held, now, cmd.sender)
        elif cmd.kind == "reference":
            self.commands.on_reference(cmd.entries, now, cmd.sender)
        elif cmd.kind == "kill":
            self._apply_kill()
        elif cmd.kind == "arm":
            self.pipe.arm()
            self.bus.event({"event": "armed", "seq": self.seq})
        elif cmd.kind == "manoeuvre":
            self._manoeuvre(cmd.name, now)

    def _apply_kill(self) -> None:
        if not self.pipe.latched & F_KILLED:
            self.pipe.latch(F_KILLED)
            self.bus.event({"event": "killed", "seq": self.seq})

    def _reject(self, kind: str, error: str, code: str = "malformed", count: int = 1) -> None:
        self.last_error = error
        self.rejected[kind] = self.rejected.get(kind, 0) + count
        n, _, _ = self._pending.get(kind, (0, "", ""))
        self._pending[kind] = (n + count, error, code)

    def _publish_rejections(self, now: float) -> None:
        for kind in list(self._pending):
            if now - self._last_rejected_event.get(kind, -np.inf) >= REJECTED_EVERY_S:
                n, error, code = self._pending.pop(kind)
                self._last_rejected_event[kind] = now
                self.bus.event({"event": "rejected", "command": kind, "error": error, "code": code, "count": n,
                                "seq": self.seq})

    # --- scripted manoeuvres (take-off, landing) ----------------------------------------
    def _manoeuvre(self, name: str, now: float) -> None:
        """Start or cancel a manoeuvre; a refusal is a rejected command like a bad payload."""
        try:
            event = self.manoeuvres.command(name, now, self.pipe.xhat, self.pipe.mode, self.pipe.armed)
        except ManoeuvreError as exc:
            raise MessageError(str(exc)) from None
        self.bus.event({**event, "seq": self.seq})

    def _fly_manoeuvre(self, now: float) -> None:
        """The running manoeuvre's reference replaces the operator's; a landing's end disarms."""
        step = self.manoeuvres.reference(now, self.r, self.pipe.xhat, self.pipe.mode, self.pipe.armed)
        if step.disarm:
            self.pipe.disarm()
        for event in step.events:
            self.bus.event({**event, "seq": self.seq})
        self.r = step.r

    def _control_messages(self) -> None:
        ctl = self.control
        while ctl is not None and ctl.poll():
            try:
                msg = ctl.recv()
            except (EOFError, OSError):      # the configuration service has gone (its end closed): the
                self.control = None          # backend is stopping, or died; the loop stops at 0 V
                self.stop_requested = True
                log.warning("the configuration service's pipe closed: the loop stops, 0 V")
                return
            if msg[0] == "design":
                _, design, request = msg
                self.pipe.swap(design, self.r)
                ctl.send(("applied", request, self.seq))
                self.bus.event({"event": "design_applied", "seq": self.seq, "mode": self.pipe.mode,
                                "estimator": self.pipe.estimator_name})
                if design.params != self.limits_params:     # a calibration changed the rig: its limits too
                    self.limits, self.limits_params = SoftLimits.of(design.params), design.params
            elif msg[0] == "zero":
                ctl.send(self._zero_encoders(msg[1]))
            elif msg[0] == "stop":
                self.stop_requested = True

    def _zero_encoders(self, request: int) -> tuple[str, int, Any]:
        """Zero the plant's encoders between two ticks, only while disarmed: the reply for ``control``."""
        if self.pipe.armed:
            return ("refused", request, "the rig is armed: zero the encoders only disarmed, the arm on the table")
        try:
            self.plant.zero_encoders()
        except (PlantTimeout, PlantFault, AttributeError) as exc:
            return ("refused", request, f"the encoders could not be zeroed: {exc}")
        self._reset_estimate = True
        self.bus.event({"event": "encoders_zeroed", "seq": self.seq})
        return ("zeroed", request, self.seq)

    # --- faults -----------------------------------------------------------------------
    def _stalled(self, late: float) -> None:
        """Latch ``stalled`` and put 0 V on the motors now (a wake-up ``late`` [s] after its deadline)."""
        self.pipe.latch(F_STALLED)
        self.plant.write(ZERO)
        self.stats.stalls += 1
        self.last_error = f"the loop stalled for {late * 1e3:.0f} ms"
        self.bus.event({"event": "stalled", "seq": self.seq, "late_ms": late * 1e3})

    # --- one tick -----------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """One period at loop time ``now`` [s] (plant, pipeline, volts, telemetry)."""
        self._drain(now)
        self._control_messages()
        flags = 0
        try:
            self.y = self.plant.read()
        except PlantTimeout:
            flags |= F_PLANT_TIMEOUT
        except PlantFault as exc:
            flags |= F_PLANT_FAULT
            self.last_error = str(exc)
        if self._reset_estimate and not flags:
            self._reset_estimate = False
            x = np.zeros(6)                        # at rest on the table: the new reading, no rates
            x[P], x[E], x[LAM] = self.y[Y_P], self.y[Y_E], self.y[Y_LAM]
            self.pipe.estimator.reset(x)
            self.pipe.xhat = x
        cfg = self.pipe.design.config
        self.r, self.deadman = self.commands.reference(now, cfg, self.limits, float(self.pipe.xhat[E]))
        self._fly_manoeuvre(now)
        if self._deadman_holds():
            flags |= F_DEADMAN
        out = self.pipe.tick(self.y, self.r, flags)
        self.r = out.r          # what the controller got (table logic): telemetry, swaps
        volts, out_flags = out.volts, out.flags
        late = self.clock() - self._deadline if self._deadline is not None else 0.0
        if self.stall_s is not None and late > self.stall_s:   # stalled inside this tick: never write its volts
            self._stalled(late)
            volts, out_flags = ZERO, out_flags | F_STALLED
        self.plant.write(volts)
        self.bus.telemetry(pack_telemetry(now, self.seq, out_flags, self.y, out.xhat, self.r, volts,
                                          self.pipe.mode, self.pipe.estimator_name, self.pipe.armed))
        self.seq += 1

    def _deadman_holds(self) -> bool:
        """The deadman as a state of the rig: nobody heard while the motors are on (it then holds
        hover). A disarmed rig holds nothing, so a free rig on its table shows no fault."""
        return bool(self.deadman and self.pipe.armed)

    def status(self) -> dict[str, Any]:
        deadman = self._deadman_holds()
        flags = self.pipe.latched | (F_DEADMAN if deadman else 0)
        return {"seq": self.seq, "armed": self.pipe.armed, "faults": fault_names(flags),
                "mode": self.pipe.mode, "estimator": self.pipe.estimator_name,
                "deadman": deadman, "rate_hz": 1.0 / self.dt, "last_error": self.last_error,
                "manoeuvre": self.manoeuvres.name,
                "limits": self.pipe.table.active() if self.pipe.armed else [], "at_rest": self._at_rest()}

    def _at_rest(self) -> bool:
        """The arm lies on its table stop (the measured elevation near ``e_min``) and nothing moves
        (the estimate's rates small): what the lease authority checks before a hand-over."""
        e, rates = float(self.y[Y_E]), np.asarray(self.pipe.xhat)[[PDOT, EDOT, LAMDOT]]
        return bool(np.isfinite(e) and abs(e - self.limits_params.e_min) <= REST_BAND
                    and np.all(np.isfinite(rates)) and np.all(np.abs(rates) <= REST_RATE))

    def health(self, elapsed: float) -> dict[str, Any]:
        """The health message: timing over the window, stalls, drops by key, rejected commands."""
        drops = self.drops.snapshot()
        plant_drops = getattr(self.plant, "drops", None)
        if plant_drops is not None:
            drops.update(plant_drops.snapshot())
        lost = getattr(self.command_source, "snapshot", None)      # what the shared memory's rings lost
        if lost is not None:
            drops.update(lost())
        return {**self.stats.summary(self.dt, elapsed), "drops": {_short(k): n for k, n in drops.items()},
                "rejected": dict(self.rejected)}

    # --- the schedule -------------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        """Run until :attr:`stop_requested` (or ``duration`` seconds); 0 V at start and stop."""
        clock, dt = self.clock, self.dt
        self.plant.configure()
        self.plant.activate()
        self.plant.write(ZERO)
        t0 = clock()
        k = seen_missed = 0
        last_k = -1                                # the last tick executed
        next_status = next_health = 0.0
        try:
            while not self.stop_requested and (duration is None or k * dt < duration):
                deadline = t0 + k * dt
                self._wait_until(deadline)
                start = clock()
                if self.plant.paced:               # from the board's own sample times, not t0 + k dt
                    late = self.plant.lateness()
                    deadline = start - late
                else:
                    late = start - deadline
                if self.stall_s is not None and late > self.stall_s:   # stall, SIGSTOP, suspend: 0 V until Arm
                    self._stalled(late)
                if late > dt and not self.plant.paced:   # overrun: skip what was missed
                    self.stats.add(late, 0.0, executed=False)
                    k = int((start - t0) / dt) + 1
                    continue
                now = k * dt
                self._deadline = deadline
                self.seq = k                       # the tick index: a skipped tick is a gap in seq
                if k > last_k + 1 and last_k >= 0:  # the plant moves on through the skipped ticks
                    self.plant.elapse(k - last_k - 1)
                last_k = k
                self.tick(now)
                self.stats.add(late, clock() - start)
                if self.plant.paced:               # samples the plant's clock took that no tick used
                    missed, seen_missed = self.plant.missed - seen_missed, self.plant.missed
                    self.stats.overruns += missed
                    k += missed
                if now >= next_status:
                    self.bus.status(self.status())
                    next_status = now + STATUS_EVERY_S
                if now >= next_health:
                    self.bus.health(self.health(clock() - t0))
                    next_health = now + HEALTH_EVERY_S
                k += 1
        finally:
            self.plant.write(ZERO)
            self.plant.deactivate()
            self.plant.cleanup()
            self.bus.status({**self.status(), "armed": False, "stopped": True})

    def _wait_until(self, deadline: float) -> None:
        if self.plant.paced:                   # read() blocks on the plant's own next sample
            return
        clock = self.clock
        remaining = deadline - clock()
        if remaining > self.spin_s:
            self.sleep(remaining - self.spin_s)
        if self.spin_s > 0:
            while clock() < deadline:
                pass
        else:
            remaining = deadline - clock()
            if remaining > 0:
                self.sleep(remaining)


def _short(key: str) -> str:
    """``helilab/<rig>/cmd/joystick`` -> ``cmd/joystick`` (keys in health are the rig's suffixes)."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "helilab" else key
