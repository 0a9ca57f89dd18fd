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
import math
import os
import time
from typing import Any, Callable

import numpy as np

from plant.io.hil_board import (BOARD_TYPES, FAULT_ENV, MESSAGES, N_ANALOG, N_ENCODERS, QERR_BUFFER_OVERFLOW,
                                QERR_CARD_NOT_FOUND, QERR_DEVICE_ERROR, QERR_INVALID_BUFFER,
                                QERR_INVALID_CARD_HANDLE, QERR_INVALID_CHANNEL, QERR_INVALID_TASK_HANDLE,
                                QERR_TASK_NOT_STARTED, QERR_WATCHDOG_EXPIRED, Board, Clock, HILError, Task,
                                _channels, _doubles, _ints)
from plant.params import HeliParams
from plant.sim.simulator import SimConfig, Simulator

__all__ = ["HILError", "Clock", "EmulatedHIL", "EmulatedHardware", "emulated_hardware", "Board", "FAULT_ENV",
           "MESSAGES", "QERR_BUFFER_OVERFLOW", "QERR_CARD_NOT_FOUND", "QERR_DEVICE_ERROR", "QERR_INVALID_BUFFER",
           "QERR_INVALID_CARD_HANDLE", "QERR_INVALID_CHANNEL", "QERR_INVALID_TASK_HANDLE",
           "QERR_TASK_NOT_STARTED", "QERR_WATCHDOG_EXPIRED"]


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
        hil = b.params.hil
        if card_type not in BOARD_TYPES or (card_type, card_identifier) != (hil.board_type, hil.board_id):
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
