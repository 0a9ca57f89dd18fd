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
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from plant.params import HeliParams
from plant.signals import Y_E, Y_LAM, Y_P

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
