"""Encoder counts <-> joint angles, as the Q8-USB reads them (4X quadrature, zero at power-up).

=======  =========  ==============  =====================================================
channel  joint      counts / rev    angle
=======  =========  ==============  =====================================================
0        travel     8192            lam = +2 pi / 8192 * counts
1        pitch      4096            p   = -2 pi / 4096 * counts + p_off
2        elev.      4096            e   = -2 pi / 4096 * counts - e_off
=======  =========  ==============  =====================================================

The encoders read 0 where the rig was powered up: the arm resting on the table (e = -e_off).
Counts and signs come from the rig file, so a rig wired differently needs no code change.

Samples that arrive over a bus are judged by :class:`Plausibility` before use: counts outside
the mechanical range plus 10 deg, a jump faster than twice the rates the state table expects,
or a ``seq`` that is not newer drop the sample; three dropped in a row, five of the last fifty,
or a second publisher raise a :class:`PlantFault`, which the loop latches.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from plant.params import HeliParams
from plant.signals import EDOT, LAMDOT, PDOT, STATE, Y_E, Y_LAM, Y_P

TRAVEL, PITCH, ELEVATION = 0, 1, 2   # encoder channels


def resolutions(params: HeliParams) -> NDArray[np.float64]:
    """Radians per count for the outputs [p, e, lam], shape (3,)."""
    enc = params.encoders
    return np.array([2 * math.pi / enc.pitch_counts, 2 * math.pi / enc.elevation_counts,
                     2 * math.pi / enc.travel_counts])


def counts_to_angles(counts: NDArray, params: HeliParams) -> NDArray[np.float64]:
    """Encoder counts [travel, pitch, elevation] (shape (3,)) -> outputs y = [p, e, lam] in rad."""
    enc = params.encoders
    c = np.asarray(counts, dtype=float)
    k = 2 * math.pi
    return np.array([
        enc.pitch_sign * k / enc.pitch_counts * c[PITCH] + params.p_off,
        enc.elevation_sign * k / enc.elevation_counts * c[ELEVATION] - params.e_off,
        enc.travel_sign * k / enc.travel_counts * c[TRAVEL],
    ])


def angles_to_counts(y: NDArray, params: HeliParams) -> NDArray[np.int64]:
    """Outputs y = [p, e, lam] in rad -> the integer counts [travel, pitch, elevation] read."""
    enc = params.encoders
    y = np.asarray(y, dtype=float)
    k = 2 * math.pi
    return np.array([
        round(enc.travel_sign * y[Y_LAM] * enc.travel_counts / k),
        round(enc.pitch_sign * (y[Y_P] - params.p_off) * enc.pitch_counts / k),
        round(enc.elevation_sign * (y[Y_E] + params.e_off) * enc.elevation_counts / k),
    ], dtype=np.int64)


class PlantFault(RuntimeError):
    """The plant's measurements cannot be trusted (implausible samples, a second publisher)."""


SEQ_MOD = 1 << 32
RATE_MARGIN = 2.0                   # x the rates the state table expects of the rig
RANGE_MARGIN = math.radians(10.0)   # beyond the mechanical stops
JUMP_SLACK_S = 0.01                 # arrival jitter allowed on top of the time between samples
FAULT_IN_A_ROW = 3
FAULT_WINDOW, FAULT_IN_WINDOW = 50, 5


def count_bounds(params: HeliParams, margin: float = RANGE_MARGIN) -> tuple[NDArray, NDArray]:
    """Lowest and highest plausible counts [travel, pitch, elevation], each shape (3,).

    Pitch within the stops +- ``margin`` [rad], elevation within its span +- ``margin``;
    travel is unbounded (a slip ring), so its bounds are the int32 range.
    """
    ends = [angles_to_counts(np.array([sp * (params.pitch_limit + margin), e, 0.0]), params)
            for sp, e in ((-1, params.e_min - margin), (1, params.e_max + margin))]
    lo, hi = np.minimum(*ends), np.maximum(*ends)
    lo[TRAVEL], hi[TRAVEL] = -(1 << 31), (1 << 31) - 1
    return lo, hi


def max_count_rates(params: HeliParams) -> NDArray[np.float64]:
    """Counts per second [travel, pitch, elevation] beyond which a jump is implausible, shape (3,)."""
    res = resolutions(params)            # rad per count on [p, e, lam]
    rates = np.array([STATE[LAMDOT].hi / res[Y_LAM], STATE[PDOT].hi / res[Y_P], STATE[EDOT].hi / res[Y_E]])
    return RATE_MARGIN * rates


def seq_newer(seq: int, last: int) -> bool:
    """Whether uint32 ``seq`` comes after ``last`` (wrapping at 2**32)."""
    d = (seq - last) % SEQ_MOD
    return 0 < d < SEQ_MOD // 2


class Plausibility:
    """Checks each encoder sample against the rig: range, speed, order, and who sent it.

    :meth:`check` returns ``None`` for a sample to use, or why it is dropped. A fault (three
    dropped in a row, :data:`FAULT_IN_WINDOW` of the last :data:`FAULT_WINDOW`, or samples from
    a second source) is kept in :attr:`fault` until :meth:`take_fault`. After a silence longer
    than ``resync_s`` [s] the next sample in range is the new baseline (a restarted bridge).
    """

    def __init__(self, params: HeliParams, resync_s: float = 0.05) -> None:
        self.lo, self.hi = count_bounds(params)
        self.rates = max_count_rates(params)
        self.resync_s = resync_s
        self.last_seq: int | None = None
        self.last_counts = np.zeros(3)
        self.last_t = -math.inf
        self.source: str | None = None
        self.in_a_row = 0
        self.recent: list[bool] = []     # dropped?, last FAULT_WINDOW samples
        self.fault: str | None = None

    def check(self, seq: int, counts: tuple[int, int, int], t: float, source: str = "") -> str | None:
        """Judge one sample (``t`` its arrival [s], ``source`` its publisher's id when known)."""
        c = np.asarray(counts, dtype=float)
        why = None
        if source and self.source and source != self.source:
            why = f"a second publisher ({source}) besides {self.source}"
            self.fault = why
        elif np.any(c < self.lo) or np.any(c > self.hi):
            why = f"counts {tuple(counts)} are outside the rig's range"
        elif self.last_seq is not None and t - self.last_t <= self.resync_s:
            if not seq_newer(seq, self.last_seq):
                why = f"seq {seq} is not newer than {self.last_seq}"
            elif np.any(np.abs(c - self.last_counts) > self.rates * (t - self.last_t + JUMP_SLACK_S) + 2):
                why = f"counts jumped from {tuple(int(v) for v in self.last_counts)} to {tuple(counts)}"
        self.recent.append(why is not None)
        if len(self.recent) > FAULT_WINDOW:
            self.recent.pop(0)
        if why is None:
            self.in_a_row = 0
            self.last_seq, self.last_counts, self.last_t = seq, c, t
            if source:
                self.source = source
            return None
        self.in_a_row += 1
        if self.in_a_row >= FAULT_IN_A_ROW:
            self.fault = f"{self.in_a_row} implausible encoder samples in a row: {why}"
        elif sum(self.recent) >= FAULT_IN_WINDOW:
            self.fault = f"{sum(self.recent)} of the last {len(self.recent)} encoder samples dropped: {why}"
        return why

    def take_fault(self) -> str | None:
        """The fault seen since the last call, if any (then cleared)."""
        fault, self.fault = self.fault, None
        if fault is not None:
            self.recent.clear()
            self.in_a_row = 0
        return fault
