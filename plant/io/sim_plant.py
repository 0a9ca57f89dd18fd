"""The simulator as a plant, in lockstep with the loop: each write advances it by one period, and
the periods the loop missed (:meth:`SimPlant.elapse`) with the volts last written, as a real rig
moves on while its amplifier holds them: the simulated time is the loop's (``t = seq · dt``).

Zeroing the encoders (:meth:`SimPlant.zero_encoders`) subtracts, from then on, whole counts
of each joint's present reading beyond the rest pose, as a board's counters preset to 0 do.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from plant.encoders import resolutions
from plant.params import HeliParams
from plant.signals import E, LAM, P, Y_E, Y_LAM, Y_P
from plant.sim.simulator import SimConfig, Simulator

ZERO = (0.0, 0.0)
MAX_ELAPSE_S = 30.0     # a longer gap (a suspended machine) is integrated this far, the rest not


class SimPlant:
    """Each :meth:`write` holds the volts for one ``dt`` and steps the simulator (not ``paced``)."""

    paced = False
    realtime = False     # a simulated rig hurts nobody: no stall latch, what was missed is integrated

    def __init__(self, params: HeliParams, dt: float, config: SimConfig = SimConfig()) -> None:
        self.params = params
        self.sim = Simulator(params, dt, config)
        self.last_volts: tuple[float, float] = ZERO
        self.offset = np.zeros(3)        # rad on [p, e, lam], whole counts: subtracted from each reading

    def configure(self) -> None:
        self.last_volts = ZERO

    def activate(self) -> None:
        pass

    def read(self) -> NDArray[np.float64]:
        return self.sim.measure() - self.offset

    def zero_encoders(self) -> None:
        rest = np.zeros(3)
        rest[Y_P], rest[Y_E] = self.params.p_off, -self.params.e_off
        res = resolutions(self.params)
        x = self.sim.state                      # the counters' own pose: noise is in the reading, not the counts
        pose = np.zeros(3)
        pose[Y_P], pose[Y_E], pose[Y_LAM] = x[P], x[E], x[LAM]
        self.offset = np.round((pose - rest) / res) * res

    def write(self, volts: Sequence[float]) -> None:
        self.last_volts = (float(volts[0]), float(volts[1]))
        self.sim.step(self.last_volts)

    def elapse(self, periods: int) -> int:
        """The loop missed ``periods`` ticks: integrate them with the volts last written (at most
        :data:`MAX_ELAPSE_S` of them); returns how many were integrated."""
        n = max(0, min(int(periods), int(MAX_ELAPSE_S / self.sim.dt)))
        volts, step = self.last_volts, self.sim.step
        for _ in range(n):
            step(volts)
        return n

    def deactivate(self) -> None:
        self.last_volts = ZERO

    def cleanup(self) -> None:
        pass
