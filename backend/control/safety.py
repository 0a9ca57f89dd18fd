"""Operator commands and their safety rules, pure (time is passed in, never read).

:class:`CommandState` holds what the operator asked last (joystick axes or explicit reference
entries) and turns it into the reference vector of :mod:`backend.control.controllers` for the active
mode, with

- the **deadman**: nothing heard for ``deadman_s`` (0.5 s) returns the reference to hover
  (joystick centred: LQR holds p = 0 and edot = 0, PD holds e = 0 and lamdot = 0, feed-forward
  holds V_s*) and reports it;
- **holders**: the most recent sender of a held stick or a reference holds it; another
  sender's heartbeat never overrides it, and a holder gone silent loses it (0.3 s for a
  held stick, ``deadman_s`` for a reference);
- **soft limits** of the rig: |p_c| <= pitch stop - 5 deg, e_c within the elevation range less
  5 deg at each end, no climb commanded within 5 deg of the top stop, |lamdot_c| within the rig's
  travel-rate limit, feed-forward volts within the motors' range;
- the **travel-rate governor**: the pitch reference may not push the travel rate past the rig's
  limit. Travel accelerates as K3 p, and a pitch already there keeps accelerating it while the
  pitch loop brings it back, so the governor looks at the rate ``TRAVEL_LEAD_S`` ahead,
  lamdot + K3 p TRAVEL_LEAD_S: a p_c of the sign that speeds the travel up is scaled down from
  full to nothing as that rate rises through the last quarter of the limit (continuous, so the
  pitch loop sees no step); a p_c that slows the travel is always let through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.control.config import LabConfig
from backend.control.controllers import joystick_reference
from backend.control.signals import R_EC, R_EDOTC, R_LAMDOTC, R_PC, R_VD, R_VS, REFERENCE
from plant.params import HeliParams

Array = NDArray[np.float64]
MARGIN = math.radians(5.0)
MAX_EDOT_C = 0.6      # rad/s
GOVERNOR_BAND = 0.25  # fraction of the travel-rate limit over which a speeding-up p_c fades out
TRAVEL_LEAD_S = 1.0   # s: how far ahead the governor looks (about the pitch loop's return time)


@dataclass(frozen=True)
class SoftLimits:
    """The reference limits of one rig.

    Attributes
    ----------
    p : bound on |p_c| [rad]
    e_lo, e_hi : range of e_c [rad]
    vs_lo, vs_hi : range of vs_ff [V]
    vd : bound on |vd_ff| [V]
    lamdot : the travel-rate soft limit [rad/s], bound on |lamdot_c| and the governor's limit
    k3 : travel acceleration per radian of pitch [1/s^2] (negative on the lab's rig)
    """

    p: float
    e_lo: float
    e_hi: float
    vs_lo: float
    vs_hi: float
    vd: float
    lamdot: float
    k3: float

    @classmethod
    def of(cls, prm: HeliParams) -> "SoftLimits":
        return cls(p=prm.pitch_limit - MARGIN, e_lo=prm.e_min + MARGIN, e_hi=prm.e_max - MARGIN,
                   vs_lo=-prm.v_s_star, vs_hi=2 * prm.v_max - prm.v_s_star, vd=prm.v_max,
                   lamdot=prm.travel_rate, k3=prm.k3)


def govern_travel(p_c: float, lim: SoftLimits, lamdot_now: float, p_now: float = 0.0) -> float:
    """The pitch reference [rad] allowed at travel rate ``lamdot_now`` [rad/s] and pitch ``p_now`` [rad].

    With the rate ahead ``w = lamdot_now + K3 p_now TRAVEL_LEAD_S``, a ``p_c`` whose travel
    acceleration ``K3 p_c`` has the sign of ``w`` is scaled by
    ``clip((limit - |w|) / (GOVERNOR_BAND * limit), 0, 1)``: full authority below 75 % of the
    limit, none at or beyond it. A ``p_c`` that slows the travel passes unchanged.
    """
    w = lamdot_now + lim.k3 * p_now * TRAVEL_LEAD_S
    if p_c * lim.k3 * w <= 0.0:
        return p_c
    room = (lim.lamdot - abs(w)) / (GOVERNOR_BAND * lim.lamdot)
    return p_c * min(max(room, 0.0), 1.0)


def limit_reference(r: Array, lim: SoftLimits, e_now: float, lamdot_now: float = 0.0,
                    p_now: float = 0.0) -> Array:
    """Clip a reference (6,) to the soft limits at elevation ``e_now`` [rad], travel rate
    ``lamdot_now`` [rad/s] and pitch ``p_now`` [rad]: no climb near the top, no p_c speeding
    the travel past its limit (:func:`govern_travel`)."""
    out = np.array(r, dtype=float)
    out[R_PC] = govern_travel(min(max(out[R_PC], -lim.p), lim.p), lim, lamdot_now, p_now)
    out[R_EC] = min(max(out[R_EC], lim.e_lo), lim.e_hi)
    out[R_EDOTC] = min(max(out[R_EDOTC], -MAX_EDOT_C), MAX_EDOT_C)
    if e_now >= lim.e_hi and out[R_EDOTC] > 0:
        out[R_EDOTC] = 0.0
    out[R_LAMDOTC] = min(max(out[R_LAMDOTC], -lim.lamdot), lim.lamdot)
    out[R_VS] = min(max(out[R_VS], lim.vs_lo), lim.vs_hi)
    out[R_VD] = min(max(out[R_VD], -lim.vd), lim.vd)
    return out


class CommandState:
    """The operator's latest command, who sent it and when (``now`` in seconds, any clock).

    Senders are told apart by an identifier (the Zenoh source id and the payload's ``client``;
    ``""`` for a sender that gives neither, so all such senders count as one). The rules:

    - a held joystick (``held: true``) or an explicit reference makes its sender the
      **holder**: the most recent holder wins;
    - a release (``held: false``, also the heartbeat) from the holder returns the stick to
      the centre; from anyone else it only keeps the deadman quiet, never overriding another
      sender's held stick or reference;
    - a holder silent for ``hold_s`` (a held stick, 0.3 s: the console sends it at 100 Hz) or
      ``deadman_s`` (a reference) loses it, the reference returning to hover, even while other
      senders' heartbeats keep the deadman quiet;
    - nothing heard from anyone for ``deadman_s``: the **deadman** holds hover and says so.
    """

    def __init__(self, deadman_s: float = 0.5, hold_s: float = 0.3) -> None:
        self.deadman_s, self.hold_s = deadman_s, hold_s
        self.last_heard = -math.inf      # any command or heartbeat
        self.holder: str | None = None   # who holds the stick or the reference
        self.holder_heard = -math.inf
        self.joystick = (0.0, 0.0)
        self.entries: dict[str, float] | None = None    # explicit reference, overrides the joystick

    def on_joystick(self, x: float, y: float, held: bool, now: float, sender: str = "") -> None:
        """A joystick message: axes in [-1, 1], ``held`` or a release/heartbeat."""
        self.last_heard = now
        if held:
            self.holder, self.holder_heard = sender, now
            self.joystick, self.entries = (x, y), None
        elif self.holder is None or (self.holder == sender and self.entries is None):
            self._release()

    def on_reference(self, entries: dict[str, float], now: float, sender: str = "") -> None:
        """Explicit reference entries by name: their sender becomes the holder."""
        self.last_heard = now
        self.holder, self.holder_heard = sender, now
        self.entries = dict(entries)

    def _release(self) -> None:
        self.holder, self.joystick, self.entries = None, (0.0, 0.0), None

    def deadman(self, now: float) -> bool:
        """True while no command or heartbeat was heard within ``deadman_s``."""
        return now - self.last_heard > self.deadman_s

    def reference(self, now: float, cfg: LabConfig, lim: SoftLimits, e_now: float) -> tuple[Array, bool]:
        """Reference (6,) for the active mode and whether the deadman holds it at hover."""
        expiry = self.deadman_s if self.entries is not None else self.hold_s
        if self.holder is not None and now - self.holder_heard > expiry:
            self._release()                       # a silent holder loses the stick
        if self.deadman(now):
            r = joystick_reference(cfg.mode, 0.0, 0.0, cfg.joystick, cfg.feedforward)
            return limit_reference(r, lim, e_now), True
        if self.entries is not None:
            r = np.zeros(6)
            for name, v in self.entries.items():
                r[REFERENCE.index(name)] = v
        else:
            r = joystick_reference(cfg.mode, *self.joystick, cfg.joystick, cfg.feedforward)
        return limit_reference(r, lim, e_now), False
