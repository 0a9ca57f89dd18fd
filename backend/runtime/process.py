"""The loop's own process: its plant, its pipeline, its shared memory, nothing else.

Keeping the loop alone in a process keeps other Python threads (the configuration service,
design computations, the UI) from delaying it through the GIL. It holds no bus connection: its
commands arrive, parsed and checked by the service, in the shared memory's command ring, and what
it publishes leaves through the out ring (:mod:`backend.runtime.shm`, :mod:`backend.runtime.link`).
Its other link is the multiprocessing connection on which designs arrive and acknowledgements
leave; when the service dies that connection closes and the loop stops at 0 V.

The one exception is a plant that *is* the bus (``--plant zenoh``, a rig speaking the I/O
protocol over Zenoh): the loop then opens a session for that plant's two keys and nothing else.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
from typing import Any

from backend.bus.keys import RigKeys
from backend.bus.logs import configure_logging
from backend.control.pipeline import Pipeline
from backend.control.safety import CommandState
from backend.runtime.link import RingBus, RingCommands
from backend.runtime.loop import EpochCheck, RealtimeLoop
from backend.runtime.shm import Block
from backend.runtime.spec import LoopSpec
from plant.io.factory import make_plant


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


def pin(cpu: int | None) -> str:
    """Pin this process to ``cpu`` (None: leave it); says where it runs."""
    if cpu is None:
        return ""
    try:
        os.sched_setaffinity(0, {cpu})
        return f", pinned to CPU {cpu}"
    except (AttributeError, OSError, ValueError) as exc:
        return f", not pinned to CPU {cpu} ({exc})"


def plant_session(spec: LoopSpec, stack: contextlib.ExitStack) -> Any:
    """The session of a plant that is the bus (``zenoh``), else None: the loop holds no other."""
    if spec.plant != "zenoh":
        return None
    from backend.bus.session import open_session

    return stack.enter_context(open_session(spec.mode, spec.listen, spec.connect, spec.auth))


def loop_main(spec: LoopSpec, control: Any) -> None:
    """Entry point of the loop process."""
    configure_logging("backend", spec.log_level)
    priority = (raise_priority() if spec.realtime else "normal") + pin(spec.cpu)
    loop_ref: list[RealtimeLoop] = []

    def on_signal(signum: int, frame: Any) -> None:
        for lp in loop_ref:
            lp.stop_requested = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    block = Block.attach(spec.shm_path)
    with contextlib.ExitStack() as stack:
        session = plant_session(spec, stack)
        rig_keys = RigKeys(spec.rig)
        plant = make_plant(spec.plant, spec.design.params, spec.design.dt, spec.sim_config, session,
                           rig_keys.io_encoders, rig_keys.io_volts, spec.plant_timeout_s)
        loop = RealtimeLoop(plant, Pipeline(spec.design), RingBus(block), spec.design.dt,
                            CommandState(spec.deadman_s), spin_s=0.0008 if spec.spin else 0.0,
                            control=control, stall_s=spec.plant_timeout_s if plant.realtime else None)
        loop_ref.append(loop)
        loop.command_source = RingCommands(block, loop.drops)
        if spec.leases:                    # the service checks each key; the loop, the epoch in force
            loop.lease = EpochCheck(lambda: block.epoch)
        control.send(("started", priority, os.getpid()))
        # everything built so far lives as long as the loop: keep the collector off it, so
        # that a full collection cannot stall a tick for milliseconds
        gc.collect()
        gc.freeze()
        loop.run()
