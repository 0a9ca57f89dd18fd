"""Scripted scenarios for headless runs: references or joystick over time, and what to measure.

A scenario is data: a reference function of time, the start state, the modes it suits, the
signals whose step response is measured and the manoeuvres commanded on the way (``(time [s],
name)`` as ``cmd/manoeuvre`` carries them). ``start`` is ``"hover"`` (x = 0, motors at V_s*/2)
or ``"table"`` (the arm resting on the table, motors off).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from backend.control.config import LabConfig
from backend.control.controllers import joystick_reference
from backend.control.modes import MODES, Mode
from backend.control.signals import R_EDOTC, R_LAMDOTC, R_PC
from plant.signals import EDOT, LAMDOT, P

Array = NDArray[np.float64]
STEP_TIME = 1.0   # s


@dataclass(frozen=True)
class Tracked:
    """A measured step: state index, reference index, display name and unit."""

    name: str
    state: int
    ref: int
    unit: str


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    modes: tuple[str, ...]
    start: str
    duration: float
    reference: Callable[[float, LabConfig], Array]
    tracked: tuple[Tracked, ...] = ()
    overrides: dict = field(default_factory=dict)   # configuration patch the scenario needs
    manoeuvres: tuple[tuple[float, str], ...] = ()  # (time [s], "takeoff" | "land" | "cancel")


def _step(index: int, size: float) -> Callable[[float, LabConfig], Array]:
    def ref(t: float, cfg: LabConfig) -> Array:
        r = np.zeros(6)
        if t >= STEP_TIME:
            r[index] = size
        return r
    return ref


# (time [s], joystick x, joystick y): take off, climb, travel both ways, settle.
JOYSTICK_SCRIPT = ((0.0, 0.0, -0.6), (3.0, 0.0, 0.0), (5.0, 0.6, 0.0), (8.0, -0.6, 0.0),
                   (11.0, 0.0, 0.3), (13.0, 0.0, 0.0))


# (time [s], joystick x, joystick y): armed on the table with the stick held full right (the
# rig must wait: no wind-up, no pitch), then climb with the stick centred sideways, then hover.
TABLE_WAIT_SCRIPT = ((0.0, 1.0, 0.0), (5.0, 0.0, -0.6), (8.0, 0.0, 0.0))
# full right stick: the pitch reference that spins the travel up until its soft limit holds it
FULL_RIGHT_SCRIPT = ((0.0, 0.0, -0.6), (2.5, 1.0, 0.0))


def _script(script: tuple[tuple[float, float, float], ...]) -> Callable[[float, LabConfig], Array]:
    def ref(t: float, cfg: LabConfig) -> Array:
        jx = jy = 0.0
        for t0, x, y in script:
            if t >= t0:
                jx, jy = x, y
        return joystick_reference(cfg.mode, jx, jy, cfg.joystick, cfg.feedforward)
    return ref


def _centred(t: float, cfg: LabConfig) -> Array:
    return np.zeros(6)


def _modes(which: Callable[[Mode], bool]) -> tuple[str, ...]:
    """The modes of :mod:`backend.control.modes` a scenario suits, in the table's order."""
    return tuple(m.name for m in MODES if which(m))


FOLLOW_PC = _modes(lambda m: "p_c" in m.references)
RATE = _modes(lambda m: m.rate)
STICK_PC = _modes(lambda m: any(s.reference == "p_c" and s.axis == "x" for s in m.joystick))


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("pitch_step", "pitch reference step of 0.2 rad at t = 1 s from hover",
             FOLLOW_PC, "hover", 6.0, _step(R_PC, 0.2),
             (Tracked("p", P, R_PC, "rad"),), {"pd": {"travel_loop": False}}),
    Scenario("elev_rate_step", "elevation-rate reference step of 0.1 rad/s at t = 1 s from hover",
             RATE, "hover", 4.0, _step(R_EDOTC, 0.1),
             (Tracked("edot", EDOT, R_EDOTC, "rad/s"),)),
    Scenario("travel_rate_step", "travel-rate reference step of 0.3 rad/s at t = 1 s from hover",
             _modes(lambda m: "lamdot_c" in m.references), "hover", 12.0, _step(R_LAMDOTC, 0.3),
             (Tracked("lamdot", LAMDOT, R_LAMDOTC, "rad/s"),)),
    Scenario("joystick_script", "scripted joystick from the table: climb, travel both ways, settle",
             _modes(lambda m: True), "table", 16.0, _script(JOYSTICK_SCRIPT)),
    Scenario("table_wait", "armed on the table with full right stick for 5 s, then a climb to hover",
             RATE, "table", 14.0, _script(TABLE_WAIT_SCRIPT)),
    Scenario("full_right", "climb off the table, then full right stick: travel spins up to its limit",
             STICK_PC, "table", 22.5, _script(FULL_RIGHT_SCRIPT)),
    Scenario("takeoff_land", "take-off manoeuvre from the table to hover, then the landing manoeuvre",
             _modes(lambda m: m.manoeuvres), "table", 28.0, _centred, manoeuvres=((0.5, "takeoff"), (14.0, "land"))),
)}
