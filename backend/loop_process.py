"""The loop's own process: its plant, its pipeline, its Zenoh session, nothing else.

Keeping the loop alone in a process keeps other Python threads (the configuration service,
design computations, the UI) from delaying it through the GIL. Its only other link is the
multiprocessing connection on which designs arrive and acknowledgements leave.
"""

from __future__ import annotations

import gc
import os
import signal
from dataclasses import dataclass
from typing import Any

import zenoh

from backend.bus import keys
from backend.bus.messages import TELEMETRY_ENCODING, encoding, to_json
from backend.bus.session import open_session
from backend.lab_design import LabDesign
from backend.loop import RealtimeLoop
from backend.pipeline import Pipeline
from backend.safety import CommandState
from plant.sim import SimConfig


@dataclass(frozen=True)
class LoopSpec:
    """Everything the loop process needs, picklable."""

    rig: str                      # key chunk
    design: LabDesign
    plant: str = "sim"            # "sim" (lockstep simulator) or "zenoh" (I/O protocol)
    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    spin: bool = False            # spin-wait the last fraction of each period (real hardware)
    realtime: bool = False        # ask the OS for real-time scheduling (SCHED_FIFO, else nice -10)
    sim_config: SimConfig = SimConfig()
    plant_timeout_s: float = 0.05
    deadman_s: float = 0.5


class ZenohLoopBus:
    """The loop's publishers, and a subscriber feeding commands into the loop's inbox."""

    def __init__(self, session: zenoh.Session, rig: str) -> None:
        drop = zenoh.CongestionControl.DROP
        self._tel = session.declare_publisher(keys.telemetry(rig), encoding=TELEMETRY_ENCODING,
                                              congestion_control=drop, express=False)
        self._status = session.declare_publisher(keys.status(rig), encoding=encoding("json", "Status"))
        self._health = session.declare_publisher(keys.health(rig), encoding=encoding("json", "Health"))
        self._event = session.declare_publisher(keys.event(rig), encoding=encoding("json", "Event"))
        self.session, self.rig = session, rig
        self._sub: Any = None

    def attach(self, loop: RealtimeLoop) -> None:
        inbox = loop.inbox

        def on_command(sample: zenoh.Sample) -> None:   # runs on a Zenoh thread: append only
            inbox.append((str(sample.key_expr).rsplit("/", 1)[-1], sample.payload.to_bytes()))

        self._sub = self.session.declare_subscriber(keys.commands(self.rig), on_command)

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
    from backend.compose import build_plant

    priority = raise_priority() if spec.realtime else "normal"

    loop_ref: list[RealtimeLoop] = []

    def on_signal(signum: int, frame: Any) -> None:
        for lp in loop_ref:
            lp.stop_requested = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with open_session(spec.mode, spec.listen, spec.connect) as session:
        bus = ZenohLoopBus(session, spec.rig)
        plant = build_plant(spec, session)
        loop = RealtimeLoop(plant, Pipeline(spec.design), bus, spec.design.dt,
                            CommandState(spec.deadman_s), spin_s=0.0008 if spec.spin else 0.0,
                            control=control)
        loop_ref.append(loop)
        bus.attach(loop)
        token = session.liveliness().declare_token(keys.alive(spec.rig))
        control.send(("started", priority, 0))
        # everything built so far lives as long as the loop: keep the collector off it, so
        # that a full collection cannot stall a tick for milliseconds
        gc.collect()
        gc.freeze()
        try:
            loop.run()
        finally:
            token.undeclare()
