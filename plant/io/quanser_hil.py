"""The real rig on a Quanser HIL board (a Q8-USB in the lab), through Quanser's HIL SDK for Python.

``from quanser.hardware import HIL, HILError, Clock`` is imported only when this plant is built
without another ``hardware`` (:func:`load_sdk`); tests pass :mod:`plant.io.hil_emulator`'s
emulated board instead. Board, channels and amplifier gain come from the rig file's ``[hil]``
table, counts per revolution and signs from its ``[encoders]`` table.

=============  ==================================================================================
transition     what the board does (each safe to repeat; 0 V on every way out)
=============  ==================================================================================
configure      ``HIL()``, ``open``; 0 V on both motors; the encoders zeroed (the loop configures
               before anything can arm, with the arm resting on the table: e = -e_off); the
               watchdog's analog expiration state set to 0 V
activate       an encoder reader task at the loop rate on ``Clock.HARDWARE_CLOCK_0``
               (``task_start(task, clock, f, HIL.INFINITE)``), and the watchdog started
deactivate     0 V, the watchdog stopped, the task stopped and deleted
cleanup        ``close``
=============  ==================================================================================

**The board paces the loop** (``paced``): :meth:`QuanserHIL.read` blocks in
``task_read_encoder`` on the board's next sample. After a late tick it reads every sample the
board took meanwhile in one call and uses the newest; the samples no tick used are counted in
:attr:`QuanserHIL.missed`, which the loop counts as overruns.

**Watchdog**: reloaded on every read; ``watchdog_reload`` returning False (or a write refused
after expiry) is a :class:`~plant.encoders.PlantFault` at the next read, which the loop latches.
The board then holds 0 V by itself; the first non-zero command afterwards (the loop sends one
only after an Arm has cleared its latched fault) clears the board's watchdog and starts it again.

**Zeroing** (:meth:`QuanserHIL.zero_encoders`, a calibration's rest step, disarmed, the arm on
the table): the encoder task is stopped, ``set_encoder_counts`` zeroes the three counters and
the task starts afresh, so no sample taken before the zero is read after it.

**Errors**: a ``HILError`` from a read puts 0 V on the outputs (as far as the board still
accepts writes) and is a ``PlantFault`` with the SDK's own message
(``get_error_message()``); a failed write is one at the next read. A failed read waits for the
next sample time before raising, so a dead board never spins the loop. Every sample is judged
by :class:`plant.encoders.Plausibility` (range, speed): impossible jumps are dropped and counted,
and repeated ones are a fault.

Assumed where Quanser's examples do not show it: ``watchdog_reload()`` returns a bool (True if
reloaded in time), as the C function's 1/0; after ``watchdog_clear`` the timer must be started
again; a task read of ``n`` samples fills ``n x 3`` counts sample by sample.
"""

from __future__ import annotations

import array
import importlib
import logging
import math
import time
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from plant.encoders import PlantFault, Plausibility, counts_to_angles
from plant.io.drops import DropCounter
from plant.io.interface import PlantTimeout
from plant.params import HeliParams

log = logging.getLogger(__name__)
SDK_MODULE = "quanser.hardware"
INSTALL_HINT = ("the HIL plant needs Quanser's SDK for Python (the quanser_api packages that come with the "
                "Quanser SDK: install the SDK, then pip install its Python wheels); "
                "or fly the emulated board with --hil-emulator")
BUFFER_S = 0.1               # the task's buffer holds this many seconds of samples (as Quanser's example)
SEQ_MOD = 1 << 32


class SdkMissing(RuntimeError):
    """Quanser's SDK is not installed."""

    user_facing = True


def load_sdk() -> Any:
    """``quanser.hardware``, or :class:`SdkMissing` saying what to install."""
    try:
        return importlib.import_module(SDK_MODULE)
    except ImportError as exc:
        raise SdkMissing(f"{INSTALL_HINT} ({exc})") from None


class QuanserHIL:
    """A rig on a HIL board, sampled by the board's clock at ``1/dt`` Hz.

    Parameters
    ----------
    params : the rig, with its ``[hil]`` and ``[encoders]`` tables
    dt : loop period [s]; the encoder task samples at ``1/dt``
    hardware : what ``quanser.hardware`` provides (``HIL``, ``HILError``, ``Clock``); None: the SDK
    clock, sleep : the wall clock [s] the adapter estimates the board's samples with, and its sleep
    """

    paced = True
    realtime = True

    def __init__(self, params: HeliParams, dt: float, hardware: Any = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        if not (math.isfinite(dt) and 1e-4 <= dt <= 0.1):
            raise ValueError(f"the HIL plant's period must lie in [0.1 ms, 100 ms], got {dt!r} s")
        self.hw = hardware if hardware is not None else load_sdk()
        self.params, self.dt, self.spec = params, dt, params.hil
        self.rate = 1.0 / dt
        self.clock, self.sleep = clock, sleep
        self.size = math.ceil(BUFFER_S * self.rate)
        self.encoder_channels = array.array("i", self.spec.encoder_channels)
        self.analog_channels = array.array("i", self.spec.analog_channels)
        self._counts_buf = array.array("i", [0] * (3 * self.size))
        self._volts = array.array("d", [0.0, 0.0])
        self.card: Any = None
        self.task: Any = None
        self.missed = 0                       # samples the board took that no tick used
        self.samples = 0                      # samples read since activate
        self.drops = DropCounter(log)
        self.plausibility = Plausibility(params, resync_s=0.05)
        self._t_start = 0.0
        self._counts: NDArray[np.float64] | None = None
        self._fault: str | None = None        # raised by the next read
        self._expired = False                 # the board's watchdog expired; cleared by a non-zero write

    # --- lifecycle --------------------------------------------------------------------------
    def configure(self) -> None:
        if self.card is not None:
            return
        card = self.hw.HIL()
        try:
            card.open(self.spec.board_type, self.spec.board_id)
        except self.hw.HILError as exc:
            raise RuntimeError(f"could not open the {self.spec.board_type} board {self.spec.board_id!r}: "
                               f"{exc.get_error_message()}") from None
        self.card = card
        try:
            card.write_analog(self.analog_channels, 2, array.array("d", [0.0, 0.0]))
            card.set_encoder_counts(self.encoder_channels, 3, array.array("i", [0, 0, 0]))
            card.watchdog_set_analog_expiration_state(self.analog_channels, 2, array.array("d", [0.0, 0.0]))
        except self.hw.HILError as exc:
            self.cleanup()
            raise RuntimeError(f"could not set up the board: {exc.get_error_message()}") from None

    def activate(self) -> None:
        if self.card is None or self.task is not None:
            return
        card = self.card
        try:
            self.task = card.task_create_encoder_reader(self.size, self.encoder_channels, 3)
            card.task_start(self.task, self.hw.Clock.HARDWARE_CLOCK_0, self.rate, self.hw.HIL.INFINITE)
            card.watchdog_start(self.spec.watchdog_s)
        except self.hw.HILError as exc:
            self.deactivate()
            raise RuntimeError(f"could not start sampling the encoders: {exc.get_error_message()}") from None
        self._t_start = self.clock()
        self.samples = self.missed = 0        # both count from activate, as the loop's run does
        self._expired = False

    def deactivate(self) -> None:
        if self.card is None:
            return
        self._zero()
        for call in (self.card.watchdog_stop,) + ((lambda: self.card.task_stop(self.task),
                                                   lambda: self.card.task_delete(self.task))
                                                  if self.task is not None else ()):
            try:
                call()
            except self.hw.HILError as exc:
                log.warning("stopping the board: %s", exc.get_error_message())
        self.task = None

    def cleanup(self) -> None:
        if self.card is None:
            return
        if self.task is not None:
            self.deactivate()
        try:
            self.card.close()
        except self.hw.HILError as exc:
            log.warning("closing the board: %s", exc.get_error_message())
        self.card = None

    # --- each tick --------------------------------------------------------------------------
    def read(self) -> NDArray[np.float64]:
        if self.task is None:                 # not activated, or a restart of the task failed
            self.sleep(self.dt)               # never spin the loop that waits on this plant
            raise PlantTimeout("the board is not sampling")
        due = int((self.clock() - self._t_start) * self.rate) + 1 - self.samples   # taken, not yet read
        try:
            if due > self.size:               # away longer than the task's buffer holds: start afresh
                self._restart_task(due)
                due = 1
            before = self.clock()
            got = self.card.task_read_encoder(self.task, min(self.size, max(1, due)), self._counts_buf)
            reloaded = self._expired or self.card.watchdog_reload()
        except self.hw.HILError as exc:
            self._zero()
            self._pace()
            raise PlantFault(f"the board's encoder read failed: {exc.get_error_message()}") from None
        self.samples += got
        self.missed += got - 1
        after = self.clock()
        if after - before > 0.25 * self.dt:
            # it waited on the board: the newest sample came in [before, after]. Anchor the board's clock
            # half a period before ``after``, so that the next read asks for one sample, not two
            self._t_start = max(before, after - 0.5 * self.dt) - (self.samples - 1) * self.dt
        else:
            # no wait: the board may hold a backlog the anchor does not see (the process was descheduled
            # after a sample came in); creep the anchor earlier until a read waits again
            self._t_start -= 0.5 * self.dt
        if not reloaded:
            self._expired = True
            self._fault = self._expiry_message()
        if self._fault is not None:
            fault, self._fault = self._fault, None
            raise PlantFault(fault)
        counts = tuple(int(c) for c in self._counts_buf[3 * (got - 1):3 * got])
        why = self.plausibility.check(self.samples % SEQ_MOD, counts, self.samples * self.dt)
        fault = self.plausibility.take_fault()
        if fault is not None:
            raise PlantFault(f"the board's encoders: {fault}")
        if why is None:
            self._counts = counts_to_angles(np.array(counts), self.params)
        else:
            self.drops.drop("hil/encoders", why)
        if self._counts is None:
            raise PlantTimeout("no plausible encoder sample from the board yet")
        return self._counts.copy()

    def lateness(self) -> float:
        """How long ago [s] the board took the sample the next read returns (negative: not yet).

        From the board's own sample times (the anchor every waiting read re-sets), so a board
        clock that runs slightly fast or slow against the host's never drifts into a stall.
        """
        return self.clock() - (self._t_start + self.samples * self.dt)

    def _restart_task(self, due: int) -> None:
        """The board took ``due`` samples since the last read, more than its buffer holds (a stall):
        count them as missed and restart the task, so the next read is a fresh sample."""
        self.card.task_stop(self.task)
        self.card.task_delete(self.task)
        self.task = None
        self.task = self.card.task_create_encoder_reader(self.size, self.encoder_channels, 3)
        self.card.task_start(self.task, self.hw.Clock.HARDWARE_CLOCK_0, self.rate, self.hw.HIL.INFINITE)
        self.missed += due
        self.samples += due
        self._t_start = self.clock() - self.samples * self.dt
        log.warning("the loop was away for %d samples: the board's encoder task restarted", due)

    def elapse(self, periods: int) -> int:
        """Missed ticks: the rig moved on its own time; nothing to integrate."""
        return 0

    def zero_encoders(self) -> None:
        """Zero the three encoder counters between two ticks (the task restarted around it)."""
        if self.card is None or self.task is None:
            raise PlantTimeout("the board is not sampling: nothing to zero")
        card = self.card
        try:
            card.task_stop(self.task)
            card.task_delete(self.task)
            self.task = None
            card.set_encoder_counts(self.encoder_channels, 3, array.array("i", [0, 0, 0]))
            self.task = card.task_create_encoder_reader(self.size, self.encoder_channels, 3)
            card.task_start(self.task, self.hw.Clock.HARDWARE_CLOCK_0, self.rate, self.hw.HIL.INFINITE)
        except self.hw.HILError as exc:
            self._zero()
            raise PlantFault(f"the board's encoders could not be zeroed: {exc.get_error_message()}") from None
        self._t_start = self.clock() - self.samples * self.dt     # the next read waits for the fresh task's first sample
        self.plausibility.last_seq = None                         # the zeroed counts are the new baseline
        self._counts = None
        log.info("the board's encoders zeroed")

    def write(self, volts: Sequence[float]) -> None:
        if self.card is None:
            return
        v = self._dac(volts)
        if self._expired:
            if v[0] == 0.0 and v[1] == 0.0:
                return                        # the board holds 0 V by itself
            try:                              # a command after an Arm: clear the board's watchdog
                self.card.watchdog_clear()
                self.card.watchdog_start(self.spec.watchdog_s)
                self._expired = False
                log.info("the board's watchdog cleared")
            except self.hw.HILError as exc:
                self._fault = f"the board's watchdog could not be cleared: {exc.get_error_message()}"
                return
        self._volts[0], self._volts[1] = v
        try:
            self.card.write_analog(self.analog_channels, 2, self._volts)
        except self.hw.HILError as exc:
            self._zero()
            self._fault = self._expiry_message() if self._expired else \
                f"the board refused the volts: {exc.get_error_message()}"

    # --- helpers ----------------------------------------------------------------------------
    def _dac(self, volts: Sequence[float]) -> tuple[float, float]:
        """Motor volts (V_f, V_b) -> DAC volts: clamped to +-v_max, a non-finite one is 0 V."""
        out = []
        for v in (float(volts[0]), float(volts[1])):
            v = min(self.params.v_max, max(-self.params.v_max, v)) if math.isfinite(v) else 0.0
            lim = self.spec.dac_limit
            out.append(min(lim, max(-lim, v / self.spec.amplifier_gain)))
        return out[0], out[1]

    def _zero(self) -> None:
        """0 V on both outputs, as far as the board still takes writes (after expiry it holds 0 V itself)."""
        try:
            self.card.write_analog(self.analog_channels, 2, array.array("d", [0.0, 0.0]))
        except self.hw.HILError as exc:
            try:
                if self.card.watchdog_is_expired():
                    self._expired = True
                    return
            except self.hw.HILError:
                pass
            log.error("could not put 0 V on the board: %s", exc.get_error_message())

    def _expiry_message(self) -> str:
        return (f"the board's watchdog expired (no reload for {self.spec.watchdog_s * 1e3:.0f} ms): "
                "it put 0 V on the motors; Arm clears it")

    def _pace(self) -> None:
        """Wait for the next sample time: a loop that gets only errors still ticks at the board's rate."""
        self.samples += 1
        wait = self._t_start + self.samples * self.dt - self.clock()
        if wait > 0:
            self.sleep(min(wait, self.dt))
