"""The one plant interface the backend flies, with a lifecycle like ros2_control's hardware.

The loop never knows which plant it has. Measurements are the outputs ``y = [p, e, lam]``
[rad], volts are ``(Vf, Vb)`` [V] (see :mod:`plant.signals`).

=============  ==============================================================  ==============
transition     what the plant does                                             safe to repeat
=============  ==============================================================  ==============
configure      open the I/O, put 0 V on both motors                            yes
activate       start sampling (subscriptions, hardware tasks)                  yes
deactivate     0 V on both motors, stop sampling                               yes
cleanup        close the I/O                                                   yes
=============  ==============================================================  ==============

Between activate and deactivate the loop calls :meth:`Plant.read` and :meth:`Plant.write` once
per tick, and :meth:`Plant.zero_encoders` between two ticks when a calibration asks for it
(only while disarmed, the arm resting on the table: the reading then is p = p_off,
e = -e_off, lam = 0). ``paced`` says whether :meth:`Plant.read` blocks until the plant's own next sample
(a board clocked in hardware): the loop then does not sleep for it, and counts the samples
such a plant took that no tick used (its ``missed``, since activate) as overruns, and takes a
tick's lateness from the plant's own sample times (its ``lateness()``), never from a
schedule on the host's clock that the board's clock would drift away from. ``realtime`` says whether
the plant moves on its own while the loop does not (hardware, a bridge): only such a plant needs
the loop's stall latch. After ticks the loop skipped (an overrun) it calls :meth:`Plant.elapse`
before the next read: hardware moved by itself and does nothing; the lockstep simulator
integrates the missed periods with the volts last written, so its time stays the loop's.
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from plant.params import HeliParams


class PlantTimeout(RuntimeError):
    """The plant gave no fresh measurement within its timeout."""


@runtime_checkable
class Plant(Protocol):
    """What the loop needs of a plant."""

    params: HeliParams
    paced: bool
    realtime: bool       # moves on its own time (hardware, a bridge): a stalled loop leaves it unattended

    def configure(self) -> None:
        """Open the I/O and put 0 V on both motors."""

    def activate(self) -> None:
        """Start sampling."""

    def read(self) -> NDArray[np.float64]:
        """Latest measured outputs ``y = [p, e, lam]`` [rad], shape (3,).

        Raises :class:`PlantTimeout` when no fresh measurement arrived in time.
        """

    def write(self, volts: Sequence[float]) -> None:
        """Command motor voltages ``(Vf, Vb)`` [V], held until the next write."""

    def elapse(self, periods: int) -> int:
        """The loop skipped ``periods`` ticks since the last write: move the plant on through them
        (a plant with its own time: nothing); returns the periods integrated."""

    def zero_encoders(self) -> None:
        """Make the present pose read as the rest pose (counts zero): the arm rests on the table."""

    def deactivate(self) -> None:
        """Put 0 V on both motors and stop sampling."""

    def cleanup(self) -> None:
        """Close the I/O."""
