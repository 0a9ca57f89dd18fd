"""The simulator as a plant, in lockstep with the loop: each write advances it by one period."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from plant.params import HeliParams
from plant.sim.simulator import SimConfig, Simulator

ZERO = (0.0, 0.0)


class SimPlant:
    """Each :meth:`write` holds the volts for one ``dt`` and steps the simulator (not ``paced``)."""

    paced = False
    realtime = False     # frozen with the loop: a stalled loop stalls the simulated world too

    def __init__(self, params: HeliParams, dt: float, config: SimConfig = SimConfig()) -> None:
        self.params = params
        self.sim = Simulator(params, dt, config)
        self.last_volts: tuple[float, float] = ZERO

    def configure(self) -> None:
        self.last_volts = ZERO

    def activate(self) -> None:
        pass

    def read(self) -> NDArray[np.float64]:
        return self.sim.measure()

    def write(self, volts: Sequence[float]) -> None:
        self.last_volts = (float(volts[0]), float(volts[1]))
        self.sim.step(self.last_volts)

    def deactivate(self) -> None:
        self.last_volts = ZERO

    def cleanup(self) -> None:
        pass
