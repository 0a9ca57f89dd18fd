"""The fixed-rate loop: read plant -> estimate -> control -> safety -> write volts -> publish.

Deadlines are absolute (tick k is due at t0 + k dt), so the loop does not drift; it sleeps to
``spin_s`` before each deadline and spins the rest (simulated rigs may skip the spin). A tick
that starts more than one period late is an overrun: the missed deadlines are skipped, never
run in a burst. The loop measures itself (period, lateness p50/p99/max, overruns, tick cost)
and publishes that as health.

Commands arrive in ``inbox`` (a deque the bus callbacks append to, never blocking the loop);
new designs arrive on ``control`` (a multiprocessing connection from the configuration service)
and are swapped in between two ticks.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from backend.bus.messages import MessageError, parse_joystick, parse_reference
from backend.bus.messages import parse_manoeuvre
from backend.bus.telemetry import pack_telemetry
from backend.control.faults import F_DEADMAN, F_KILLED, F_PLANT_TIMEOUT, fault_names
from backend.control.manoeuvres import NAMES as MANOEUVRES, ManoeuvreError, Manoeuvres
from backend.control.pipeline import ZERO, Pipeline
from backend.control.safety import CommandState, SoftLimits
from backend.control.signals import REFERENCE_NAMES
from plant.io.interface import Plant, PlantTimeout
from plant.signals import E

STATUS_EVERY_S = 0.1
HEALTH_EVERY_S = 1.0


class LoopBus(Protocol):
    """What the loop publishes; the Zenoh implementation lives in :mod:`backend.runtime.process`."""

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

    def __post_init__(self) -> None:
        self.lateness = np.zeros(self.window)
        self.cost = np.zeros(self.window)

    def add(self, lateness: float, cost: float) -> None:
        i = self.n % self.window
        self.lateness[i], self.cost[i] = lateness, cost
        self.n += 1
        self.ticks += 1

    def summary(self, dt: float, elapsed: float) -> dict[str, float]:
        k = min(self.n, self.window)
        lat, cost = self.lateness[:k] * 1e3, self.cost[:k] * 1e3
        pct = (lambda a, q: float(np.percentile(a, q)) if k else 0.0)  # noqa: E731
        return {"period_ms": dt * 1e3, "rate_hz": self.ticks / elapsed if elapsed > 0 else 0.0,
                "lateness_p50_ms": pct(lat, 50), "lateness_p99_ms": pct(lat, 99),
                "lateness_max_ms": float(lat.max()) if k else 0.0,
                "cost_p50_ms": pct(cost, 50), "cost_p99_ms": pct(cost, 99),
                "overruns": self.overruns, "ticks": self.ticks}


class RealtimeLoop:
    """Flies ``pipeline`` on ``plant`` at ``1/dt`` with the operator's commands."""

    def __init__(self, plant: Plant, pipeline: Pipeline, bus: LoopBus, dt: float,
                 commands: CommandState | None = None, spin_s: float = 0.0008,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, control: Any = None) -> None:
        self.plant, self.pipe, self.bus, self.dt = plant, pipeline, bus, dt
        self.commands = commands or CommandState()
        self.inbox: collections.deque[tuple[str, bytes]] = collections.deque()
        self.spin_s, self.clock, self.sleep, self.control = spin_s, clock, sleep, control
        self.limits = SoftLimits.of(plant.params)
        self.stats = LoopStats(window=max(1, int(round(5.0 / dt))))
        self.seq = 0
        self.stop_requested = False
        self.y = np.zeros(3)
        self.r = np.zeros(6)
        self.deadman = True
        self.last_error = ""
        self.manoeuvres = Manoeuvres(plant.params)

    # --- commands ---------------------------------------------------------------------
    def _drain(self, now: float) -> None:
        while self.inbox:
            kind, payload = self.inbox.popleft()
            try:
                if kind == "joystick":
                    self.commands.on_joystick(*parse_joystick(payload), now)
                elif kind == "reference":
                    self.commands.on_reference(parse_reference(payload, REFERENCE_NAMES), now)
                elif kind == "kill":
                    self.pipe.latch(F_KILLED)
                    self.bus.event({"event": "killed", "seq": self.seq})
                elif kind == "arm":
                    self.pipe.arm()
                    self.bus.event({"event": "armed", "seq": self.seq})
                elif kind == "manoeuvre":
                    self._manoeuvre(parse_manoeuvre(payload, MANOEUVRES), now)
                else:
                    raise MessageError(f"unknown command {kind!r}")
            except MessageError as exc:
                self.last_error = str(exc)
                self.bus.event({"event": "rejected", "command": kind, "error": str(exc)})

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
            msg = ctl.recv()
            if msg[0] == "design":
                _, design, request = msg
                self.pipe.swap(design, self.r)
                ctl.send(("applied", request, self.seq))
                self.bus.event({"event": "design_applied", "seq": self.seq, "mode": self.pipe.mode,
                                "estimator": self.pipe.estimator_name})
            elif msg[0] == "stop":
                self.stop_requested = True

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
        cfg = self.pipe.design.config
        self.r, self.deadman = self.commands.reference(now, cfg, self.limits, float(self.pipe.xhat[E]))
        self._fly_manoeuvre(now)
        if self.deadman:
            flags |= F_DEADMAN
        out = self.pipe.tick(self.y, self.r, flags)
        self.r = out.r          # what the controller got (table logic): telemetry, swaps
        self.plant.write(out.volts)
        self.bus.telemetry(pack_telemetry(now, self.seq, out.flags, self.y, out.xhat, self.r, out.volts,
                                          self.pipe.mode, self.pipe.estimator_name, self.pipe.armed))
        self.seq += 1

    def status(self) -> dict[str, Any]:
        flags = self.pipe.latched | (F_DEADMAN if self.deadman else 0)
        return {"seq": self.seq, "armed": self.pipe.armed, "faults": fault_names(flags),
                "mode": self.pipe.mode, "estimator": self.pipe.estimator_name,
                "deadman": self.deadman, "rate_hz": 1.0 / self.dt, "last_error": self.last_error,
                "manoeuvre": self.manoeuvres.name,
                "limits": self.pipe.table.active() if self.pipe.armed else []}

    # --- the schedule -------------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        """Run until :attr:`stop_requested` (or ``duration`` seconds); 0 V at start and stop."""
        clock, dt = self.clock, self.dt
        self.plant.configure()
        self.plant.activate()
        self.plant.write(ZERO)
        t0 = clock()
        k = 0
        next_status = next_health = 0.0
        try:
            while not self.stop_requested and (duration is None or k * dt < duration):
                deadline = t0 + k * dt
                self._wait_until(deadline)
                start = clock()
                late = start - deadline
                if late > dt:                      # overrun: skip what was missed
                    self.stats.overruns += 1
                    k = int((start - t0) / dt) + 1
                    continue
                now = k * dt
                self.tick(now)
                self.stats.add(late, clock() - start)
                if now >= next_status:
                    self.bus.status(self.status())
                    next_status = now + STATUS_EVERY_S
                if now >= next_health:
                    self.bus.health(self.stats.summary(dt, clock() - t0))
                    next_health = now + HEALTH_EVERY_S
                k += 1
        finally:
            self.plant.write(ZERO)
            self.plant.deactivate()
            self.plant.cleanup()
            self.bus.status({**self.status(), "armed": False, "stopped": True})

    def _wait_until(self, deadline: float) -> None:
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
