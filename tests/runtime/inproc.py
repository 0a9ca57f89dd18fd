"""The loop in this process, on its own fake clock, with the backend's own bus objects.

:class:`InprocLoop` runs :class:`RealtimeLoop` in a thread: time moves only when the loop sleeps
(one period a tick, no overruns unless a test stalls it), so its rules (latches, aggregation,
budgets, deadman) are judged in the loop's time, never the machine's. It is wired as in
``helilab backend``, in one process: the loop reads its commands from a shared-memory block and
writes into it (:mod:`backend.runtime.link`); the service's :class:`CommandIntake` and
:class:`Outbox` link that block to an in-process Zenoh peer, and a client session in the same
process talks to it as the console does (no router, no other process); with ``service`` the
configuration service answers the rig's queryables as ``helilab backend`` does.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing as mp
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import numpy as np

from backend.bus import keys
from backend.bus.messages import to_json
from backend.bus.telemetry import unpack_telemetry
from backend.control.pipeline import Pipeline
from backend.control.safety import CommandState
from backend.runtime.intake import CommandIntake
from backend.runtime.link import RingBus, RingCommands
from backend.runtime.loop import RealtimeLoop
from backend.runtime.outbox import Outbox
from backend.runtime.service import ConfigService, serve_config
from backend.runtime.shm import Block
from plant.io.sim_plant import SimPlant
from plant.sim.simulator import SimConfig
from tests.labproc import pair

_RIGS = itertools.count()


@contextmanager
def zenoh_pair() -> Iterator[tuple[Any, Any]]:
    """A peer listening on loopback (the backend's side) and a client connected to it
    (:func:`tests.labproc.pair`: a port the peer holds from the start)."""
    with pair() as (peer, client, _):
        yield peer, client


def wait_for(cond: Callable[[], Any], timeout: float = 20.0, what: str | Callable[[], str] = "condition") -> None:
    """Poll ``cond()`` (real time: Zenoh's delivery) until true; a timeout fails with ``what``
    (a callable: what it says at the timeout, the state then, not at the call)."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what() if callable(what) else what}")
        time.sleep(0.01)


class RecordingBus(RingBus):
    """The loop's bus (its out ring), also keeping what the loop published (telemetry with its loop time)."""

    def __init__(self, block: Block, clock: Callable[[], float]) -> None:
        super().__init__(block)
        self.clock = clock
        self.telemetry_log: list[tuple[float, Any]] = []
        self.status_log: list[dict] = []
        self.health_log: list[dict] = []
        self.events: list[dict] = []

    def telemetry(self, payload: bytes) -> None:
        self.telemetry_log.append((self.clock(), unpack_telemetry(payload)))
        super().telemetry(payload)

    def status(self, obj: dict[str, Any]) -> None:
        self.status_log.append(obj)
        super().status(obj)

    def health(self, obj: dict[str, Any]) -> None:
        self.health_log.append(obj)
        super().health(obj)

    def event(self, obj: dict[str, Any]) -> None:
        self.events.append(obj)
        super().event(obj)


class InprocLoop:
    """A rig of its own (a fresh key) flown by :class:`RealtimeLoop` in a thread on a fake clock.

    ``each_tick`` callables run in the loop's thread at every sleep with the loop time (a test's
    script); ``real_pause_s`` of real sleep a tick lets Zenoh deliver meanwhile.
    """

    def __init__(self, design: Any, peer: Any, client: Any, plant: Any = None, stall_s: float | None = 0.05,
                 service: bool = False, real_pause_s: float = 0.0003) -> None:
        self.t = 100.0
        self.rig = f"inproc{next(_RIGS)}"
        self.keys = keys.RigKeys(self.rig)
        self.client, self.real_pause_s = client, real_pause_s
        self.each_tick: list[Callable[[float], None]] = []
        self._running = threading.Event()
        self._running.set()
        self._paused = threading.Event()
        self._jump = 0.0
        self.block = Block.in_memory()
        self.bus = RecordingBus(self.block, self.clock)
        self.intake = CommandIntake(self.block, self.keys)
        self.outbox = Outbox(self.block, peer, self.keys, before=self.intake.pump).start()
        plant = plant if plant is not None else SimPlant(design.params, design.dt, SimConfig())
        self.writes: list[tuple[float, tuple[float, float], int]] = []    # (loop time, volts, seq)
        write = plant.write
        plant.write = lambda v: (self.writes.append((self.t, tuple(float(x) for x in v), self.loop.seq)),
                                 write(v))
        control, self._queryables = None, []
        if service:
            mine, control = mp.Pipe()
            self.service = ConfigService(design, mine, None, lambda obj: None)
            self._queryables = list(serve_config(peer, self.keys, self.service))
        self.loop = RealtimeLoop(plant, Pipeline(design), self.bus, design.dt, CommandState(0.5), spin_s=0.0,
                                 clock=self.clock, sleep=self._sleep, control=control, stall_s=stall_s)
        self.loop.command_source = RingCommands(self.block, self.loop.drops)
        self.intake.attach(peer)
        self.thread = threading.Thread(target=self.loop.run, name=f"loop-{self.rig}", daemon=True)
        self.thread.start()

    # --- the fake clock -----------------------------------------------------------------
    def clock(self) -> float:
        return self.t

    def _sleep(self, s: float) -> None:
        self.t += max(0.0, s)
        for fn in list(self.each_tick):
            fn(self.t)
        if not self._running.is_set():          # stopped as by SIGSTOP: no tick, no time
            self._paused.set()
            self._running.wait()
            self.t += self._jump
            self._jump = 0.0
        time.sleep(self.real_pause_s)

    @contextmanager
    def stopped(self, seconds: float) -> Iterator[None]:
        """The loop thread held between two ticks; on leaving, its clock ``seconds`` later."""
        self._paused.clear()
        self._running.clear()
        wait_for(self._paused.is_set, 20, "the loop thread to stop")
        try:
            yield
        finally:
            self._jump = seconds
            self._running.set()

    # --- what the loop published ---------------------------------------------------------
    def latest(self) -> Any:
        return self.bus.telemetry_log[-1][1]

    def telemetry_since(self, t0: float) -> list[Any]:
        return [tm for t, tm in list(self.bus.telemetry_log) if t >= t0]

    # --- the console's side: commands and queries over Zenoh ---------------------------------
    def put(self, key: str, obj: dict | bytes) -> None:
        self.client.put(key, obj if isinstance(obj, bytes) else to_json(obj))

    def hold(self, key: str, obj: dict, seconds: float) -> None:
        """Send ``obj`` every 20 ms of loop time for ``seconds`` of loop time (heartbeats)."""
        end = self.t + seconds
        while self.t < end:
            mark = self.t
            self.put(key, obj)
            wait_for(lambda: self.t >= mark + 0.02 or not self.thread.is_alive(), 20, "the loop ticking")

    def query(self, key: str, payload: dict | bytes | None = None, timeout: float = 20.0) -> tuple[bool, dict]:
        data = payload if isinstance(payload, (bytes, type(None))) else to_json(payload)
        for reply in self.client.get(key, payload=data, timeout=timeout):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            return False, json.loads(reply.err.payload.to_bytes())
        raise AssertionError(f"no reply on {key}")

    def close(self) -> None:
        self.each_tick.clear()
        self._running.set()
        self.loop.stop_requested = True
        self.thread.join(20)
        for q in self._queryables:
            q.undeclare()
        self.outbox.stop()
        self.intake.close()


def ticking(lp: InprocLoop, ticks: int = 20, timeout: float = 20.0) -> None:
    """The loop thread alive and ``ticks`` more ticks published."""
    assert lp.thread.is_alive()
    seq = lp.latest().seq
    wait_for(lambda: lp.latest().seq > seq + ticks, timeout, "telemetry ticking")


def finite_within(lp: InprocLoop, t0: float, v_max: float) -> None:
    """Every volt the loop published since loop time ``t0`` finite and within ``v_max``."""
    for tm in lp.telemetry_since(t0):
        assert all(np.isfinite(v) and abs(v) <= v_max for v in tm.u), tm
