"""The plant's signals, tabled once: state, motor input, linear input and measured outputs.

Every name, unit, range and index of these vectors lives here; the model, the estimators, the
telemetry message, the recording schemas and exports and the console's columns are built from
these tables (as Drake builds its named vectors from one table).

State ``x`` (shape ``(..., 6)``):

=====  =======  ======  ===============  ===================================================
index  name     unit    range            meaning
=====  =======  ======  ===============  ===================================================
0      p        rad     [-0.6, 0.6]      pitch, positive when the front rotor is up
1      pdot     rad/s   [-10, 10]        pitch rate
2      e        rad     [-0.6, 0.6]      elevation, 0 with the arm horizontal, positive up
3      edot     rad/s   [-5, 5]          elevation rate
4      lam      rad     unbounded        travel about the vertical axis (slip ring)
5      lamdot   rad/s   [-5, 5]          travel rate; positive pitch drives it negative
=====  =======  ======  ===============  ===================================================

Input ``u`` [V]: ``Vf``, ``Vb`` (front and back motor). Linear input (deviation from hover,
eq. 7): ``Vs~ = Vf + Vb - V_s*``, ``Vd~ = Vf - Vb``. Outputs ``y`` [rad]: ``p, e, lam`` as the
encoders measure them. The ranges are what a plot or plausibility check expects of the rig,
not the physical stops (those come from the rig file).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator


@dataclass(frozen=True)
class Signal:
    """One entry of a named vector: ``name`` (an identifier), ``unit``, expected range, text."""

    name: str
    unit: str
    lo: float
    hi: float
    label: str       # for people: "ṗ", "V_f"
    meaning: str


@dataclass(frozen=True)
class SignalTable:
    """A named vector: its entries in index order."""

    name: str
    signals: tuple[Signal, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(s.label for s in self.signals)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(s.unit for s in self.signals)

    def index(self, name: str) -> int:
        """The index of entry ``name``; ValueError naming the table when unknown."""
        for i, s in enumerate(self.signals):
            if s.name == name:
                return i
        raise ValueError(f"{self.name} has no entry {name!r}; entries: {list(self.names)}")

    def __len__(self) -> int:
        return len(self.signals)

    def __iter__(self) -> Iterator[Signal]:
        return iter(self.signals)

    def __getitem__(self, i: int) -> Signal:
        return self.signals[i]


INF = math.inf
STATE = SignalTable("state", (
    Signal("p", "rad", -0.6, 0.6, "p", "pitch, positive when the front rotor is up"),
    Signal("pdot", "rad/s", -10.0, 10.0, "ṗ", "pitch rate"),
    Signal("e", "rad", -0.6, 0.6, "e", "elevation, 0 with the arm horizontal, positive up"),
    Signal("edot", "rad/s", -5.0, 5.0, "ė", "elevation rate"),
    Signal("lam", "rad", -INF, INF, "λ", "travel about the vertical axis"),
    Signal("lamdot", "rad/s", -5.0, 5.0, "λ̇", "travel rate"),
))
INPUT = SignalTable("input", (
    Signal("Vf", "V", -5.0, 5.0, "V_f", "front motor voltage"),
    Signal("Vb", "V", -5.0, 5.0, "V_b", "back motor voltage"),
))
LINEAR_INPUT = SignalTable("linear input", (
    Signal("Vs", "V", -10.0, 10.0, "Ṽ_s", "voltage sum less the hover sum V_s*"),
    Signal("Vd", "V", -10.0, 10.0, "Ṽ_d", "voltage difference Vf - Vb"),
))
OUTPUT = SignalTable("output", (
    Signal("p", "rad", -0.6, 0.6, "p", "measured pitch"),
    Signal("e", "rad", -0.6, 0.6, "e", "measured elevation"),
    Signal("lam", "rad", -INF, INF, "λ", "measured travel"),
))

# indices by name, as eq. (16) writes them
P, PDOT, E, EDOT, LAM, LAMDOT = (STATE.index(n) for n in ("p", "pdot", "e", "edot", "lam", "lamdot"))
VF, VB = INPUT.index("Vf"), INPUT.index("Vb")
VS, VD = LINEAR_INPUT.index("Vs"), LINEAR_INPUT.index("Vd")
Y_P, Y_E, Y_LAM = OUTPUT.index("p"), OUTPUT.index("e"), OUTPUT.index("lam")
ANGLES = (P, E, LAM)            # the state entries the encoders measure, in output order
RATES = (PDOT, EDOT, LAMDOT)    # their rates, in the same order
