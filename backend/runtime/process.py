"""The loop's own process: its plant, its pipeline, its Zenoh session, nothing else.

Keeping the loop alone in a process keeps other Python threads (the configuration service,
design computations, the UI) from delaying it through the GIL. Its only other link is the
multiprocessing connection on which designs arrive and acknowledgements leave.
"""

from __future__ import annotations

import gc
import os
import signal
from typing import Any, Callable

import zenoh

from backend.bus import keys
from backend.bus.commands import LEASE_KEY_SUFFIX, MAX_COMMAND_BYTES, LeaseCheck
from backend.bus.messages import encoding, to_json
from backend.bus.telemetry import TELEMETRY_ENCODING
from backend.bus.logs import configure_logging
from backend.bus.session import open_session
from backend.control.pipeline import Pipeline
from backend.control.safety import CommandState
from backend.runtime.loop import RealtimeLoop
from backend.runtime.spec import LoopSpec
from plant.io.factory import make_plant
from plant.io.zenoh_plant import source_of


COMMAND_QUEUE = 256          # commands waiting in the bus for the loop


class ZenohLoopBus:
    """The loop's publishers, and a subscriber feeding commands into the loop's inbox."""

    def __init__(self, session: zenoh.Session, rig_keys: keys.RigKeys) -> None:
        drop = zenoh.CongestionControl.DROP
        k = self.keys = rig_keys
        self._tel = session.declare_publisher(k.telemetry, encoding=TELEMETRY_ENCODING,
                                              congestion_control=drop, express=False)
        self._status = session.declare_publisher(k.status, encoding=encoding("json", "Status"))
        self._health = session.declare_publisher(k.health, encoding=encoding("json", "Health"))
        self._event = session.declare_publisher(k.event, encoding=encoding("json", "Event"))
        self.session = session
        self._sub: Any = None
        self._kill_sub: Any = None

    def attach(self, loop: RealtimeLoop, leases: bool = False, lease_secret: str = "") -> None:
        """Commands queue in Zenoh (a ring: under a flood the oldest go, and no Python runs
        on the bus's threads for them); the loop takes at most a budget of them each tick.
        A kill also sets the loop's flag from its own subscriber, so no flood can delay it.
        With ``leases``, the loop follows the lease authority's epoch too, and the key of each
        epoch is made here, on the lease subscriber's thread, from ``lease_secret``."""
        self._sub = self.session.declare_subscriber(self.keys.commands, zenoh.handlers.RingChannel(COMMAND_QUEUE))
        if leases:
            check = loop.lease = LeaseCheck(lease_secret, self.keys.rig)   # no lease yet: only kill passes
            self._lease_sub = self.session.declare_subscriber(
                self.keys.key(LEASE_KEY_SUFFIX), lambda s: check.heard(s.payload.to_bytes()[:65536]))

        def on_kill(sample: zenoh.Sample) -> None:      # a Zenoh thread: set a property, nothing else
            loop.kill_requested = True

        self._kill_sub = self.session.declare_subscriber(self.keys.kill, on_kill)
        loop.command_source = self.take_commands

    def take_commands(self, submit: Callable[..., None], budget: int) -> None:
        """Hand up to ``budget`` queued commands to ``submit`` (the loop's thread)."""
        for _ in range(budget):
            sample = self._sub.try_recv()
            if sample is None:
                return
            key = str(sample.key_expr)
            n = len(sample.payload)
            data = sample.payload.to_bytes() if n <= MAX_COMMAND_BYTES else None   # never copy a flood
            submit(key.rsplit("/", 1)[-1], data, source_of(sample), keys.suffix(key), size=n)

    def telemetry(self, payload: bytes) -> None:
        self._tel.put(payload)

    def status(self, obj: dict[str, Any]) -> None:
        self._status.put(to_json(obj))

    def health(self, obj: dict[str, Any]) -> None:
        self._health.put(to_json(obj))

    def event(self, obj: dict[str, Any]) -> None:
        self._event.put(to_json(obj))


def raise_priority() -> str:
    """SCHED_FIFO priority 50 if the OS allows it, else nice -10, else nothing; says which."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        return "SCHED_FIFO 50"
    except (AttributeError, PermissionError, OSError):
        pass
    try:
        os.nice(-10)
        return "nice -10"
    except (AttributeError, PermissionError, OSError):
        return "normal (no permission to raise it)"


def loop_main(spec: LoopSpec, control: Any) -> None:
    """Entry point of the loop process."""
    configure_logging("backend", spec.log_level)
    priority = raise_priority() if spec.realtime else "normal"

    loop_ref: list[RealtimeLoop] = []

    def on_signal(signum: int, frame: Any) -> None:
        for lp in loop_ref:
            lp.stop_requested = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with open_session(spec.mode, spec.listen, spec.connect, spec.auth) as session:
        rig_keys = keys.RigKeys(spec.rig)
        bus = ZenohLoopBus(session, rig_keys)
        plant = make_plant(spec.plant, spec.design.params, spec.design.dt, spec.sim_config, session,
                           rig_keys.io_encoders, rig_keys.io_volts, spec.plant_timeout_s)
        loop = RealtimeLoop(plant, Pipeline(spec.design), bus, spec.design.dt,
                            CommandState(spec.deadman_s), spin_s=0.0008 if spec.spin else 0.0,
                            control=control, stall_s=spec.plant_timeout_s if plant.realtime else None)
        loop_ref.append(loop)
        bus.attach(loop, spec.leases, spec.lease_secret)
        token = session.liveliness().declare_token(rig_keys.alive)
        control.send(("started", priority, 0))
        # everything built so far lives as long as the loop: keep the collector off it, so
        # that a full collection cannot stall a tick for milliseconds
        gc.collect()
        gc.freeze()
        try:
            loop.run()
        finally:
            token.undeclare()
