"""The emulated HIL board's insides: its error codes, buffers, tasks, watchdog and simulated rig.

:mod:`plant.io.hil_emulator` puts the SDK's call signatures in front of a :class:`Board`; its
docstring says what is emulated and what is assumed. The board is advanced lazily
(:meth:`Board.advance`): each sample instant of the running task in turn steps the simulator
with the outputs held since the last one, after the watchdog has had its say at that instant.
"""

from __future__ import annotations

import array
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from plant.encoders import angles_to_counts
from plant.params import HeliParams
from plant.sim.simulator import SimConfig, Simulator

log = logging.getLogger("plant.io.hil_emulator")

BOARD_TYPES = ("q8_usb", "q8", "q8_series", "q2_usb", "qpid_e", "qube_servo2_usb")
FAULT_ENV = "HELILAB_HIL_EMULATOR_FAULT"
JUMP_COUNTS = 300          # the jump of count_jump@ (pitch, 26 deg): far beyond what it moves in a sample

# error codes (this module's numbering; names as the SDK's)
QERR_INVALID_CARD_HANDLE = 1
QERR_CARD_NOT_FOUND = 2
QERR_INVALID_TASK_HANDLE = 3
QERR_INVALID_BUFFER = 4
QERR_INVALID_CHANNEL = 5
QERR_WATCHDOG_EXPIRED = 6
QERR_BUFFER_OVERFLOW = 7
QERR_TASK_NOT_STARTED = 8
QERR_DEVICE_ERROR = 9
MESSAGES = {
    QERR_INVALID_CARD_HANDLE: "The card handle is invalid: the board is not open.",
    QERR_CARD_NOT_FOUND: "The board type or identifier does not name a board that is present.",
    QERR_INVALID_TASK_HANDLE: "The task handle is invalid.",
    QERR_INVALID_BUFFER: "A buffer is of the wrong type or too short for the channels or samples.",
    QERR_INVALID_CHANNEL: "A channel number is not one of the board's channels.",
    QERR_WATCHDOG_EXPIRED: "The watchdog timer expired: the outputs are in their expiration state "
                           "until the watchdog is cleared.",
    QERR_BUFFER_OVERFLOW: "The task's buffer overflowed: samples were lost.",
    QERR_TASK_NOT_STARTED: "The task has not been started.",
    QERR_DEVICE_ERROR: "The board did not respond (a communication error on the bus).",
}
N_ENCODERS, N_ANALOG = 8, 8   # a Q8-USB's channels


class HILError(Exception):
    """A failed HIL call: ``error_code`` and :meth:`get_error_message`, as the SDK's."""

    def __init__(self, error_code: int) -> None:
        super().__init__(error_code)
        self.error_code = error_code

    def get_error_message(self) -> str:
        return MESSAGES.get(self.error_code, f"HIL error {self.error_code}")


class Clock:
    """The task clocks (only the board's first hardware clock is emulated)."""

    SYSTEM_CLOCK_1 = -1
    HARDWARE_CLOCK_0 = 0
    HARDWARE_CLOCK_1 = 1


def _ints(buf: Any, n: int, what: str) -> list[int]:
    """The first ``n`` integers of an integer buffer (array ``"i"``/``"I"`` or numpy int32/uint32)."""
    if isinstance(buf, array.array) and buf.typecode in "iI":
        ok = True
    else:
        ok = isinstance(buf, np.ndarray) and buf.dtype in (np.int32, np.uint32) and buf.ndim == 1
    if not ok or not (0 <= n <= len(buf)):
        log.debug("%s: bad buffer %r for %d", what, type(buf), n)
        raise HILError(QERR_INVALID_BUFFER)
    return [int(v) for v in buf[:n]]


def _doubles(buf: Any, n: int) -> list[float]:
    if isinstance(buf, array.array) and buf.typecode == "d":
        ok = True
    else:
        ok = isinstance(buf, np.ndarray) and buf.dtype == np.float64 and buf.ndim == 1
    if not ok or not (0 <= n <= len(buf)):
        raise HILError(QERR_INVALID_BUFFER)
    return [float(v) for v in buf[:n]]


def _channels(buf: Any, n: int, limit: int) -> list[int]:
    chans = _ints(buf, n, "channels")
    if any(not 0 <= c < limit for c in chans):
        raise HILError(QERR_INVALID_CHANNEL)
    return chans


@dataclass
class Task:
    """An encoder reader task: its channels, buffer and clock."""

    size: int
    channels: list[int]
    rate: float = 0.0
    t_start: float = math.nan
    produced: int = 0                  # samples taken since start
    buffer: list[list[int]] = field(default_factory=list)
    overflowed: bool = False
    running: bool = False


class Board:
    """The emulated board: its rig (a simulator), outputs, counters, tasks and watchdog."""

    def __init__(self, params: HeliParams, config: SimConfig = SimConfig(),
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        self.params, self.config, self.clock, self.sleep = params, config, clock, sleep
        self.lock = threading.RLock()
        self.sim = Simulator(params, 1e-3, config)
        self.is_open = False
        self.outputs = [0.0] * N_ANALOG             # DAC volts
        self.expiration = [math.nan] * N_ANALOG     # NaN: not configured (the output is left alone)
        self.presets = [0] * N_ENCODERS             # counter = physical counts - ref + preset
        self.refs = [0] * N_ENCODERS
        self.jumps = [0] * N_ENCODERS
        self.tasks: dict[int, Task] = {}
        self._next_task = 1
        self.watchdog_timeout: float | None = None
        self.last_reload = math.nan
        self.expired = False
        self.expired_at = math.nan                  # clock time the outputs went to their expiration state
        self.read_error: int | None = None          # a read fault injected: every read raises it
        self.scheduled: list[tuple[float, str]] = []  # (seconds after a task starts, fault)

    # --- the physical rig -------------------------------------------------------------------
    def physical_counts(self) -> list[int]:
        """Each encoder channel's count from the rig's pose (zero at rest), channels 0..7."""
        travel, pitch, elevation = angles_to_counts(self.sim.measure(), self.params)
        out = [0] * N_ENCODERS
        for joint_counts, ch in zip((travel, pitch, elevation), self.params.hil.encoder_channels):
            out[ch] = int(joint_counts)
        return out

    def counters(self) -> list[int]:
        phys = self.physical_counts()
        return [phys[c] - self.refs[c] + self.presets[c] + self.jumps[c] for c in range(N_ENCODERS)]

    def motor_volts(self) -> tuple[float, float]:
        """(V_f, V_b) [V] at the motors from the outputs on the rig's analog channels."""
        gain = self.params.hil.amplifier_gain
        front, back = self.params.hil.analog_channels
        return self.outputs[front] * gain, self.outputs[back] * gain

    def advance(self, now: float) -> None:
        """Simulate every sample instant up to ``now`` [s] (and the watchdog's expiry in its turn).

        The running task's clock drives the rig (one task: the HIL plant's encoder reader).
        """
        task = next((t for t in self.tasks.values() if t.running), None)
        while task is not None and task.t_start + task.produced / task.rate <= now:
            t_k = task.t_start + task.produced / task.rate
            self._check_watchdog(t_k)
            self._scheduled_faults(t_k - task.t_start)
            if task.produced > 0:
                self.sim.step(self.motor_volts())
            counts = self.counters()
            task.buffer.append([counts[c] for c in task.channels])
            if len(task.buffer) > task.size:
                del task.buffer[0]
                task.overflowed = True
            task.produced += 1
        self._check_watchdog(now)

    def _check_watchdog(self, t: float) -> None:
        if self.watchdog_timeout is None or self.expired or t <= self.last_reload + self.watchdog_timeout:
            return
        self.expired = True
        self.expired_at = self.last_reload + self.watchdog_timeout
        for ch, v in enumerate(self.expiration):
            if not math.isnan(v):
                self.outputs[ch] = v
        log.warning("emulated %s: watchdog expired %.0f ms after its last reload; analog outputs now %s V "
                    "(from clock %.6f s)", self.params.hil.board_type, self.watchdog_timeout * 1e3,
                    [self.outputs[c] for c in self.params.hil.analog_channels], self.expired_at)

    def _scheduled_faults(self, since_start: float) -> None:
        while self.scheduled and self.scheduled[0][0] <= since_start:
            _, fault = self.scheduled.pop(0)
            if fault == "read_error":
                self.fail_reads()
            else:
                self.jump_counts(self.params.hil.encoder_channels[1], JUMP_COUNTS)

    # --- faults for tests and demos -----------------------------------------------------------
    def fail_reads(self, code: int = QERR_DEVICE_ERROR) -> None:
        """Every task read raises ``HILError(code)`` from now on."""
        with self.lock:
            self.read_error = code
        log.warning("emulated board: task reads fail from now on (%s)", MESSAGES.get(code, code))

    def jump_counts(self, channel: int, counts: int) -> None:
        """Counter ``channel`` jumps by ``counts`` and stays offset (a slipping encoder)."""
        with self.lock:
            self.jumps[channel] += counts
        log.warning("emulated board: encoder %d jumps by %d counts", channel, counts)

    def schedule(self, spec: str) -> None:
        """A fault as ``read_error@SECONDS`` or ``count_jump@SECONDS`` after a task starts."""
        kind, _, at = spec.partition("@")
        try:
            seconds = float(at)
        except ValueError:
            seconds = math.nan
        if kind not in ("read_error", "count_jump") or not (math.isfinite(seconds) and 0 <= seconds <= 3600):
            raise ValueError(f"{FAULT_ENV} must be read_error@SECONDS or count_jump@SECONDS (0..3600), "
                             f"got {spec[:80]!r}")
        self.scheduled = sorted([*self.scheduled, (seconds, kind)])
