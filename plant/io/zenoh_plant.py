"""The Zenoh I/O plant: a rig whose I/O lives in another process, speaking the I/O protocol.

The backend side (:class:`ZenohPlant`) subscribes to the rig's encoder key (counts out of the
rig) and puts its volts key (volts in); the payloads are in :mod:`plant.io.codec`, and the keys
are passed in by whoever composes the plant. A hardware bridge (zenoh-pico on a
microcontroller, a PC beside the I/O board) or ``helilab plant`` (a simulated rig,
:func:`serve_simulated_rig`) is the other side. The bridge zeroes its motors when volts stop
arriving for ``watchdog_s``, like the Q8-USB's hardware watchdog, clamps what it receives to
+-v_max, treats a non-finite volt as 0 V and, after its watchdog tripped, resumes only
from a 0 V packet (:class:`plant.io.codec.BridgeGate`).

Every encoder sample is judged by :class:`plant.encoders.Plausibility` on the Zenoh thread;
a dropped one is counted by key (``drops``), and a fault makes the next :meth:`ZenohPlant.read`
raise :class:`plant.encoders.PlantFault`. Zeroing the encoders (:meth:`ZenohPlant.zero_encoders`)
keeps the bridge's latest counts as an offset subtracted from every sample from then on (the
bridge's own counters are not touched), and the plausibility checks judge the zeroed counts.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Sequence

import numpy as np
import zenoh
from numpy.typing import NDArray

from plant.encoders import PlantFault, Plausibility, angles_to_counts, counts_to_angles
from plant.io.codec import (ENCODERS_SCHEMA, VOLTS_SCHEMA, BridgeGate, CodecError, pack_encoders, pack_volts,
                            unpack_encoders, unpack_volts)
from plant.io.drops import DropCounter
from plant.io.interface import PlantTimeout
from plant.params import HeliParams
from plant.sim.simulator import SimConfig, Simulator

log = logging.getLogger(__name__)
ENCODERS_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(ENCODERS_SCHEMA)
VOLTS_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(VOLTS_SCHEMA)


def source_of(sample: zenoh.Sample) -> str:
    """The publisher's id (``zid:eid``) when the sample carries source info, else ``""``."""
    info = sample.source_info
    if info is None:
        return ""
    sid = info.source_id
    return f"{sid.zid}:{sid.eid}"


class ZenohPlant:
    """Plant over the bus: :meth:`read` raises :class:`PlantTimeout` when counts go stale and
    :class:`PlantFault` once per fault the plausibility checks found."""

    paced = False
    realtime = True

    def __init__(self, params: HeliParams, session: zenoh.Session, encoders_key: str, volts_key: str,
                 timeout_s: float = 0.05) -> None:
        self.params, self.session, self.timeout_s = params, session, timeout_s
        self.encoders_key, self.volts_key = encoders_key, volts_key
        self.drops = DropCounter(log)
        self._lock = threading.Lock()
        self._counts: tuple[int, int, int] | None = None
        self._heard = -np.inf
        self._seq = 0
        self._offset = np.zeros(3, dtype=np.int64)   # raw counts that read as zero
        self._raw: NDArray[np.int64] | None = None    # the latest raw counts that passed
        self._sub = self._pub = None
        self.plausibility = Plausibility(params, resync_s=timeout_s)
        self._fault: str | None = None

    def _on_encoders(self, sample: zenoh.Sample) -> None:   # a Zenoh thread: judge and store
        try:
            seq, _, counts = unpack_encoders(sample.payload.to_bytes())
        except CodecError as exc:
            self.drops.drop(self.encoders_key, exc)
            return
        now = time.monotonic()
        with self._lock:
            raw = np.asarray(counts, dtype=np.int64)
            zeroed = tuple(int(c) for c in raw - self._offset)
            why = self.plausibility.check(seq, zeroed, now, source_of(sample))
            fault = self.plausibility.take_fault()
            if fault is not None:
                self._fault = fault
            if why is None:
                self._counts, self._heard, self._raw = zeroed, now, raw
        if why is not None:
            self.drops.drop(self.encoders_key, why)

    def configure(self) -> None:
        if self._pub is None:
            self._pub = self.session.declare_publisher(self.volts_key, encoding=VOLTS_ENCODING,
                                                       congestion_control=zenoh.CongestionControl.DROP,
                                                       express=True)
        self.write((0.0, 0.0))

    def activate(self) -> None:
        if self._sub is None:
            self._sub = self.session.declare_subscriber(self.encoders_key, self._on_encoders)

    def read(self) -> NDArray[np.float64]:
        with self._lock:
            counts, heard, fault, self._fault = self._counts, self._heard, self._fault, None
        if fault is not None:
            raise PlantFault(f"{self.encoders_key}: {fault}")
        if counts is None or time.monotonic() - heard > self.timeout_s:
            raise PlantTimeout(f"no encoder counts on {self.encoders_key} for {self.timeout_s * 1e3:.0f} ms")
        return counts_to_angles(counts, self.params)

    def elapse(self, periods: int) -> int:
        """Missed ticks: the rig moved on its own time; nothing to integrate."""
        return 0

    def zero_encoders(self) -> None:
        with self._lock:
            if self._raw is None:
                raise PlantTimeout(f"no encoder counts on {self.encoders_key} to zero")
            self._offset = self._raw.copy()
            self._counts = (0, 0, 0)
            self.plausibility.last_counts = np.zeros(3)

    def write(self, volts: Sequence[float]) -> None:
        if self._pub is not None:
            self._pub.put(pack_volts(self._seq, float(volts[0]), float(volts[1])))
            self._seq += 1

    def deactivate(self) -> None:
        if self._pub is not None:
            self.write((0.0, 0.0))
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    def cleanup(self) -> None:
        if self._pub is not None:
            self._pub.undeclare()
            self._pub = None


def serve_simulated_rig(params: HeliParams, session: zenoh.Session, encoders_key: str, volts_key: str,
                        rate_hz: float = 500.0, config: SimConfig = SimConfig(), watchdog_s: float = 0.1,
                        stop: threading.Event | None = None) -> None:
    """``helilab plant``: a simulated rig in real time, counts out and volts in over the bus."""
    stop = stop or threading.Event()
    dt = 1.0 / rate_hz
    sim = Simulator(params, dt, config)
    gate = BridgeGate(params.v_max, watchdog_s)
    lock = threading.Lock()
    drops = DropCounter(log)

    def on_volts(sample: zenoh.Sample) -> None:   # a Zenoh thread: decode and hand to the gate
        try:
            seq, vf, vb = unpack_volts(sample.payload.to_bytes())
        except CodecError as exc:
            drops.drop(volts_key, exc)
            return
        with lock:
            gate.receive(seq, vf, vb, time.monotonic())

    sub = session.declare_subscriber(volts_key, on_volts)
    pub = session.declare_publisher(encoders_key, encoding=ENCODERS_ENCODING,
                                    congestion_control=zenoh.CongestionControl.DROP, express=True)
    t0 = time.monotonic()
    k = 0
    try:
        while not stop.is_set():
            deadline = t0 + k * dt
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            with lock:
                u = list(gate.output(time.monotonic()))
            counts = angles_to_counts(sim.measure(), params)
            pub.put(pack_encoders(k, int(sim.t * 1e9), tuple(int(c) for c in counts)))
            sim.step(u)
            k += 1
    finally:
        sub.undeclare()
        pub.undeclare()
