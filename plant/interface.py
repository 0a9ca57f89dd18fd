"""The one plant interface the backend flies: start, read measurements, write volts, stop.

The simulated plant, the Zenoh I/O plant and (next) the Quanser HIL adapter implement it; the
loop never knows which one it has. Measurements are the outputs ``y = [p, e, lam]`` [rad]
(see :mod:`plant.model`); volts are ``[Vf, Vb]`` [V].
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from plant.params import HeliParams
from plant.sim import SimConfig, Simulator


class PlantTimeout(RuntimeError):
    """The plant gave no fresh measurement within its timeout."""


@runtime_checkable
class Plant(Protocol):
    """What the loop needs of a plant."""

    params: HeliParams

    def start(self) -> None:
        """Open the I/O and put 0 V on both motors."""

    def read(self) -> NDArray[np.float64]:
        """Latest measured outputs ``y = [p, e, lam]`` [rad], shape (3,).

        Raises :class:`PlantTimeout` when no fresh measurement arrived in time.
        """

    def write(self, volts: NDArray[np.float64]) -> None:
        """Command motor voltages ``[Vf, Vb]`` [V], shape (2,), held until the next write."""

    def stop(self) -> None:
        """Put 0 V on both motors and close the I/O. Safe to call twice."""


class SimPlant:
    """The simulator as a plant, in lockstep: each :meth:`write` advances it by one ``dt``."""

    def __init__(self, params: HeliParams, dt: float, config: SimConfig = SimConfig()) -> None:
        self.params = params
        self.sim = Simulator(params, dt, config)
        self.last_volts = np.zeros(2)

    def start(self) -> None:
        self.last_volts = np.zeros(2)

    def read(self) -> NDArray[np.float64]:
        return self.sim.measure()

    def write(self, volts: NDArray[np.float64]) -> None:
        self.last_volts = np.asarray(volts, dtype=float)
        self.sim.step(self.last_volts)

    def stop(self) -> None:
        self.last_volts = np.zeros(2)
