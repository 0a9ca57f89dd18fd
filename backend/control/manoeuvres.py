"""Scripted take-off and landing, pure: time is passed in, the state estimate too, no clocks.

A manoeuvre replaces the operator's reference while it runs:

- **take-off** climbs from wherever the arm is (the table, usually) to hover, e = 0, along a
  trapezoidal elevation profile (``climb_rate``, ``accel``). Rate modes (LQR, LQR + I) get
  ``edot_c = profile rate + k_e (profile - e)``, PD gets ``e_c = profile``; p_c and lamdot_c
  are 0. It is done once the profile has ended and e has stayed within ``hover_tol`` of 0 for
  ``settle_s``; the operator's reference (centred: hover) takes over from there.
- **land** descends along the same kind of profile at ``descent_rate`` to ``press`` below the
  table, so that the head settles on it and stays pressed; once the arm has stayed within
  ``rest_band`` of the table for ``rest_s`` the loop disarms (0 V, no fault).

The end conditions look at the elevation only: a rate estimated from encoder counts (the
filtered derivative) jumps by a count's worth at each count, which a slow settle keeps making.

Operator input (a reference other than the centred one: a deflected joystick, an explicit
reference) cancels either manoeuvre and the operator flies on from where the arm is; the deadman
(nothing heard) keeps a landing landing and a take-off climbing, since both end in the state the
deadman asks for. A disarm (kill, a fault) or a switch to feed-forward cancels too. Feed-forward
has no elevation loop, so manoeuvres are refused there, and whenever the rig is not armed.

=============  ==========================================================================
payload        effect (``helilab/<rig>/cmd/manoeuvre``)
=============  ==========================================================================
``takeoff``    start the take-off (armed, closed-loop mode); replaces a running landing
``land``       start the landing (armed, closed-loop mode); replaces a running take-off
``cancel``     stop the running manoeuvre; the operator's reference takes over
=============  ==========================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.control import modes
from backend.control.safety import MAX_EDOT_C
from backend.control.signals import R_EC, R_EDOTC
from plant.params import HeliParams
from plant.signals import E

Array = NDArray[np.float64]
NAMES = ("takeoff", "land", "cancel")


def closed_loop() -> tuple[str, ...]:
    """The modes manoeuvres may fly (:mod:`backend.control.modes`)."""
    return tuple(m.name for m in modes.MODES if m.manoeuvres)


class ManoeuvreError(ValueError):
    """A manoeuvre refused in the rig's present state (not armed, no elevation loop)."""


@dataclass(frozen=True)
class ManoeuvreConfig:
    """Profiles and end conditions of the manoeuvres (SI units, angles in rad)."""

    climb_rate: float = 0.1           # rad/s, take-off's elevation rate
    descent_rate: float = 0.08        # rad/s, landing's elevation rate
    accel: float = 0.1                # rad/s^2, the profiles' start and end
    k_e: float = 1.5                  # 1/s, rate modes: edot_c per rad of elevation error
    hover_tol: float = math.radians(2.0)   # take-off done: |e| below this ...
    settle_s: float = 1.0             # s ... for this long, after the profile's end
    press: float = math.radians(3.0)  # landing's target below the table
    rest_band: float = math.radians(1.0)   # landing done: e within this of the table ...
    rest_s: float = 0.5               # s ... for this long


def trapezoid(t: float, distance: float, v_max: float, accel: float) -> tuple[float, float]:
    """Position [rad] and rate [rad/s] at time ``t`` [s] of a rest-to-rest trapezoidal move.

    Parameters
    ----------
    t : time since the start [s]; before 0 the move has not started, after its end it holds
    distance : length of the move [rad], >= 0
    v_max : cruise rate [rad/s], > 0
    accel : acceleration and deceleration [rad/s^2], > 0
    """
    if distance <= 0.0 or t <= 0.0:
        return 0.0, 0.0
    t_acc = v_max / accel
    if accel * t_acc * t_acc > distance:             # never reaches cruise: a triangle
        t_acc = math.sqrt(distance / accel)
        v_max = accel * t_acc
    t_cruise = (distance - accel * t_acc * t_acc) / v_max
    t_end = 2.0 * t_acc + t_cruise
    if t >= t_end:
        return distance, 0.0
    if t < t_acc:
        return 0.5 * accel * t * t, accel * t
    if t < t_acc + t_cruise:
        return 0.5 * accel * t_acc * t_acc + v_max * (t - t_acc), v_max
    left = t_end - t
    return distance - 0.5 * accel * left * left, accel * left


@dataclass
class ManoeuvreStep:
    """What one tick of :meth:`Manoeuvres.reference` gives the loop."""

    r: Array                  # (6,) reference for the pipeline
    disarm: bool = False      # the landing has ended: disarm before this tick
    events: list[dict[str, Any]] = field(default_factory=list)   # to publish


class Manoeuvres:
    """The running manoeuvre (at most one) of one rig.

    Parameters
    ----------
    params : the rig (its table ``e_min``)
    config : profiles and end conditions
    """

    def __init__(self, params: HeliParams, config: ManoeuvreConfig = ManoeuvreConfig()) -> None:
        self.params, self.cfg = params, config
        self.name = ""            # "takeoff", "land" or "" (none running)
        self._t0 = 0.0
        self._e0 = 0.0
        self._goal = 0.0
        self._still_since: float | None = None

    def command(self, name: str, now: float, xhat: Array, mode: str, armed: bool) -> dict[str, Any]:
        """Start or cancel a manoeuvre at loop time ``now`` [s]; returns the event to publish.

        Raises
        ------
        ManoeuvreError : the rig is not armed, or its mode has no elevation loop
        ValueError : ``name`` is not one of :data:`NAMES`
        """
        if name not in NAMES:
            raise ValueError(f"manoeuvre: unknown name {name!r}; known: {list(NAMES)}")
        if name == "cancel":
            was, self.name = self.name, ""
            return {"event": "manoeuvre", "name": was, "state": "cancelled", "by": "command"}
        if not armed:
            raise ManoeuvreError(f"manoeuvre: {name} needs the rig armed (press Arm first)")
        if not modes.MODE[mode].manoeuvres:
            raise ManoeuvreError(f"manoeuvre: {name} needs an elevation loop; mode {mode!r} has "
                                 f"none (use one of {list(closed_loop())})")
        e = float(xhat[E])
        self.name, self._t0, self._e0, self._still_since = name, now, e, None
        self._goal = 0.0 if name == "takeoff" else self.params.e_min - self.cfg.press
        return {"event": "manoeuvre", "name": name, "state": "started"}

    def _profile(self, now: float) -> tuple[float, float]:
        """Elevation [rad] and its rate [rad/s] the profile asks for at ``now``."""
        c = self.cfg
        rate = c.climb_rate if self.name == "takeoff" else c.descent_rate
        d = self._goal - self._e0
        s, sdot = trapezoid(now - self._t0, abs(d), rate, c.accel)
        sign = 1.0 if d >= 0 else -1.0
        return self._e0 + sign * s, sign * sdot

    def _finished(self, now: float, xhat: Array) -> bool:
        """True once the end condition has held for its time."""
        c = self.cfg
        e = float(xhat[E])
        if self.name == "takeoff":
            there, hold = abs(e) < c.hover_tol and self._profile(now)[1] == 0.0, c.settle_s
        else:
            there, hold = e - self.params.e_min < c.rest_band, c.rest_s
        if not there:
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = now
        return now - self._still_since >= hold

    def reference(self, now: float, r_op: Array, xhat: Array, mode: str, armed: bool) -> ManoeuvreStep:
        """The reference for this tick: the operator's ``r_op`` (6,) or the manoeuvre's.

        ``r_op`` is what the operator's commands ask for (the centred joystick's zeros while
        nobody commands anything, or under the deadman).
        """
        if not self.name:
            return ManoeuvreStep(r_op)
        why = ("disarmed" if not armed else "mode" if not modes.MODE[mode].manoeuvres
               else "operator" if np.any(np.asarray(r_op) != 0.0) else "")
        if why:
            was, self.name = self.name, ""
            return ManoeuvreStep(r_op, events=[{"event": "manoeuvre", "name": was, "state": "cancelled",
                                                "by": why}])
        if self._finished(now, xhat):
            was, self.name = self.name, ""
            done = {"event": "manoeuvre", "name": was, "state": "done"}
            if was == "land":
                done["disarmed"] = True
            return ManoeuvreStep(r_op, disarm=was == "land", events=[done])
        e_ref, edot_ref = self._profile(now)
        r = np.zeros(6)
        if not modes.MODE[mode].rate:          # an elevation reference (PD's)
            r[R_EC] = e_ref
        else:
            edot_c = edot_ref + self.cfg.k_e * (e_ref - float(xhat[E]))
            r[R_EDOTC] = min(max(edot_c, -MAX_EDOT_C), MAX_EDOT_C)
        return ManoeuvreStep(r)
