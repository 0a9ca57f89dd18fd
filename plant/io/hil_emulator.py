"""An emulated Quanser HIL board: the subset of ``quanser.hardware`` that the HIL plant uses.

:func:`emulated_hardware` returns an object with the names ``HIL``, ``HILError`` and ``Clock``,
called as the SDK's Python examples call them, backed by :class:`plant.sim.simulator.Simulator`.
:class:`plant.io.quanser_hil.QuanserHIL` takes it in place of the SDK, so the real adapter
flies in tests and demos (``helilab backend --plant hil --hil-emulator``).

==========================================  ================================================
call                                        what the emulated board does
==========================================  ================================================
``HIL()``, ``open(type, id)``, ``close()``  a board of a known type; the counters read 0
                                            where the arm is at open (power-up)
``write_analog(ch, n, volts)``              the outputs, held until the next write; motor
                                            volts = DAC volts x the rig's amplifier gain
``set_encoder_counts(ch, n, counts)``       presets the counters
``task_create_encoder_reader(size, ch, n)``  a task sampling the encoders into a buffer of
                                            ``size`` samples
``task_start(task, clock, f, n)``           samples at ``f`` Hz from now on; the simulated
                                            rig advances one ``1/f`` step per sample
``task_read_encoder(task, n, counts)``      blocks until ``n`` samples are in, returns ``n``
``task_stop``, ``task_delete``              stops sampling; frees the task
``watchdog_set_analog_expiration_state``    what the outputs go to at expiry
``watchdog_start(timeout)``                 the timer; ``watchdog_reload()`` returns True if
                                            reloaded in time, False if it had expired
``watchdog_is_expired()``, ``_clear()``,    as the C API's header describes them
``_stop()``
==========================================  ================================================

Buffers are ``array.array`` (channels ``"i"`` or ``"I"``, counts ``"i"``, volts ``"d"``) or
numpy arrays of the same kinds, as in Quanser's examples; anything else, or a buffer shorter
than the channels or samples asked for, raises :class:`HILError`.

Time is the wall clock (``time.monotonic``), and the board is advanced lazily on each call:
every sample instant since the last call is simulated in turn, and a watchdog that went
``timeout`` seconds without a reload puts its expiration state on the outputs at that very
instant, before the next step. So a loop process that is stopped (SIGSTOP) with the board
inside it finds, once resumed, the rig as it would be had the board zeroed its motors exactly
``timeout`` after the last reload; that expiry is logged with its time.

Where the SDK's examples and the C header do not say, this emulator assumes (and the adapter
copes with either way):

- after expiry the board refuses analog writes (``QERR_WATCHDOG_EXPIRED``: "prevents further
  access to the hardware" in the header) until ``watchdog_clear``; encoder tasks keep sampling;
  after a clear the timer must be started again;
- a task buffer holding more than its ``size`` unread samples raises ``QERR_BUFFER_OVERFLOW``
  on the next read, once, and keeps the newest ``size`` samples;
- a read of ``n`` samples fills ``n x channels`` counts, sample by sample;
- the error codes are this module's own numbering, with the SDK's names.

Faults for tests and demos: :meth:`Board.fail_reads` (every read raises from then on),
:meth:`Board.jump_counts` (a counter jumps by a number of counts, as a slipping encoder), and the
environment variable ``HELILAB_HIL_EMULATOR_FAULT`` = ``read_error@SECONDS`` or
``count_jump@SECONDS`` (seconds after the task starts), read when the board is built.
"""

from __future__ import annotations

import array
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from plant.encoders import angles_to_counts
from plant.params import HeliParams
from plant.sim.simulator import SimConfig, Simulator

log = logging.getLogger(__name__)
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
        """Simulate every sample instant up to ``now`` [s] (and the watchdog's expiry in its turn)."""
        running = [t for t in self.tasks.values() if t.running]
        if not running:
            self._check_watchdog(now)
            return
        task = running[0]                           # one clock drives the rig
        while task.t_start + task.produced / task.rate <= now:
            t_k = task.t_start + task.produced / task.rate
            self._check_watchdog(t_k)
            self._scheduled_faults(t_k - task.t_start)
            if task.produced > 0:
                self.sim.step(self.motor_volts())
            counts = self.counters()
            for t in running:
                t.buffer.append([counts[c] for c in t.channels])
                if len(t.buffer) > t.size:
                    del t.buffer[0]
                    t.overflowed = True
                t.produced += 1 if t is not task else 0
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
        log.warning("emulated %s: watchdog expired %.0f ms after its last reload; analog outputs now %s V",
                    self.params.hil.board_type, self.watchdog_timeout * 1e3,
                    [self.outputs[c] for c in self.params.hil.analog_channels])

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


class EmulatedHIL:
    """One handle on the :class:`Board` (``HIL`` of the SDK); ``_board`` is set per emulator."""

    INFINITE = -1
    _board: Board

    def __init__(self) -> None:
        self._open = False

    def _card(self) -> Board:
        if not self._open:
            raise HILError(QERR_INVALID_CARD_HANDLE)
        return self._board

    def _task(self, task: int) -> Task:
        t = self._card().tasks.get(task)
        if t is None:
            raise HILError(QERR_INVALID_TASK_HANDLE)
        return t

    def open(self, card_type: str, card_identifier: str) -> None:
        b = self._board
        if card_type != b.params.hil.board_type or card_type not in BOARD_TYPES or card_identifier != b.params.hil.board_id:
            raise HILError(QERR_CARD_NOT_FOUND)
        with b.lock:
            if not b.is_open:             # power-up: the counters read 0 wherever the arm is
                b.refs = b.physical_counts()
                b.is_open = True
        self._open = True

    def close(self) -> None:
        if self._open:
            b = self._board
            with b.lock:
                for t in b.tasks.values():
                    t.running = False
                b.tasks.clear()
                b.is_open = False
            self._open = False

    def write_analog(self, channels: Any, num_channels: int, buffer: Any) -> None:
        b = self._card()
        chans, volts = _channels(channels, num_channels, N_ANALOG), _doubles(buffer, num_channels)
        if not all(math.isfinite(v) for v in volts):
            raise HILError(QERR_INVALID_BUFFER)
        with b.lock:
            b.advance(b.clock())
            if b.expired:
                raise HILError(QERR_WATCHDOG_EXPIRED)
            lim = b.params.hil.dac_limit
            for c, v in zip(chans, volts):
                b.outputs[c] = min(lim, max(-lim, v))

    def set_encoder_counts(self, channels: Any, num_channels: int, buffer: Any) -> None:
        b = self._card()
        chans, counts = _channels(channels, num_channels, N_ENCODERS), _ints(buffer, num_channels, "counts")
        with b.lock:
            b.advance(b.clock())
            phys = b.physical_counts()
            for c, v in zip(chans, counts):
                b.refs[c], b.presets[c], b.jumps[c] = phys[c], v, 0

    def task_create_encoder_reader(self, samples_in_buffer: int, channels: Any, num_channels: int) -> int:
        b = self._card()
        chans = _channels(channels, num_channels, N_ENCODERS)
        if not (isinstance(samples_in_buffer, int) and samples_in_buffer > 0):
            raise HILError(QERR_INVALID_BUFFER)
        with b.lock:
            handle = b._next_task
            b._next_task += 1
            b.tasks[handle] = Task(samples_in_buffer, chans)
        return handle

    def task_start(self, task: int, clock: int, frequency: float, num_samples: int) -> None:
        t = self._task(task)
        b = self._board
        if clock != Clock.HARDWARE_CLOCK_0 or not (math.isfinite(frequency) and 0 < frequency <= 10_000):
            raise HILError(QERR_INVALID_CHANNEL)
        with b.lock:
            state, motors = b.sim.state, b.sim.motor_volts
            b.sim = Simulator(b.params, 1.0 / frequency, b.config, x0=state)
            b.sim.reset(state, motors)
            t.rate, t.t_start, t.produced, t.buffer, t.running = frequency, b.clock(), 0, [], True

    def task_read_encoder(self, task: int, num_samples: int, buffer: Any) -> int:
        t = self._task(task)
        b = self._board
        if not isinstance(buffer, (array.array, np.ndarray)) or len(buffer) < num_samples * len(t.channels) \
                or num_samples < 1:
            raise HILError(QERR_INVALID_BUFFER)
        _ints(buffer, 0, "counts")
        while True:
            with b.lock:
                if not t.running:
                    raise HILError(QERR_TASK_NOT_STARTED)
                now = b.clock()
                b.advance(now)
                if b.read_error is not None:
                    raise HILError(b.read_error)
                if t.overflowed:
                    t.overflowed = False
                    raise HILError(QERR_BUFFER_OVERFLOW)
                if len(t.buffer) >= num_samples:
                    n = len(t.channels)
                    for s in range(num_samples):
                        buffer[s * n:(s + 1) * n] = array.array(buffer.typecode, t.buffer[s]) \
                            if isinstance(buffer, array.array) else np.asarray(t.buffer[s], dtype=buffer.dtype)
                    del t.buffer[:num_samples]
                    return num_samples
                due = t.t_start + (t.produced + num_samples - len(t.buffer) - 1) / t.rate
            b.sleep(max(0.0, due - now))

    def task_stop(self, task: int) -> None:
        t = self._task(task)
        with self._board.lock:
            self._board.advance(self._board.clock())
            t.running = False

    def task_delete(self, task: int) -> None:
        self._task(task)
        with self._board.lock:
            del self._board.tasks[task]

    def watchdog_set_analog_expiration_state(self, channels: Any, num_channels: int, voltages: Any) -> None:
        b = self._card()
        chans, volts = _channels(channels, num_channels, N_ANALOG), _doubles(voltages, num_channels)
        with b.lock:
            for c, v in zip(chans, volts):
                b.expiration[c] = v

    def watchdog_start(self, timeout: float) -> None:
        b = self._card()
        if not (math.isfinite(timeout) and timeout > 0):
            raise HILError(QERR_INVALID_BUFFER)
        with b.lock:
            b.advance(b.clock())
            b.watchdog_timeout, b.last_reload = timeout, b.clock()

    def watchdog_reload(self) -> bool:
        b = self._card()
        with b.lock:
            b.advance(b.clock())
            if b.expired:
                return False
            b.last_reload = b.clock()
            return True

    def watchdog_is_expired(self) -> bool:
        b = self._card()
        with b.lock:
            b.advance(b.clock())
            return b.expired

    def watchdog_clear(self) -> None:
        b = self._card()
        with b.lock:
            b.advance(b.clock())
            b.expired, b.watchdog_timeout = False, None

    def watchdog_stop(self) -> None:
        b = self._card()
        with b.lock:
            b.advance(b.clock())
            b.watchdog_timeout = None


class EmulatedHardware:
    """What ``from quanser.hardware import HIL, HILError, Clock`` gives, for one emulated board."""

    HILError = HILError
    Clock = Clock

    def __init__(self, board: Board) -> None:
        self.board = board
        self.HIL = type("HIL", (EmulatedHIL,), {"_board": board})


def emulated_hardware(params: HeliParams, config: SimConfig = SimConfig(),
                      clock: Callable[[], float] = time.monotonic,
                      sleep: Callable[[float], None] = time.sleep) -> EmulatedHardware:
    """A fresh emulated board for ``params``'s ``[hil]`` table (faults from :data:`FAULT_ENV`)."""
    board = Board(params, config, clock, sleep)
    spec = os.environ.get(FAULT_ENV, "")
    if spec:
        board.schedule(spec[:100])
    return EmulatedHardware(board)
