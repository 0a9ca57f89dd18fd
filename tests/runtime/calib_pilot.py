"""A steady operator for the calibration tests: holds the rig level in feed-forward over the bus.

It does what the lab asks of a person in the hover step, from telemetry alone: a PID on the
measured elevation through V_s and one on the measured pitch through V_d, rates from a line
fitted to the last 0.1 s of readings. It sends either references (``vs_ff``, ``vd_ff``) or the
joystick, through the backend's dead zone and the feed-forward gains, as a person's stick would.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from backend.bus import keys
from backend.control.config import FeedforwardConfig, JoystickConfig
from plant.signals import Y_E, Y_P

RATE_HZ = 100.0
CLIMB = 0.1          # rad/s of the elevation reference, from where the arm is up to level


def undead(v: float, width: float) -> float:
    """The stick position whose dead-zoned value is ``v`` (in [-1, 1])."""
    v = min(max(v, -1.0), 1.0)
    if v == 0.0:
        return 0.0
    return float(np.sign(v) * (abs(v) * (1.0 - width) + width))


class LevelPilot(threading.Thread):
    """Holds e = 0 and p = 0 on a feed-forward rig; ``client`` is a tests.labproc.Client."""

    def __init__(self, client, rig: str = "default", joystick: bool = False,
                 gains_e: tuple[float, float, float] = (15.0, 23.0, 4.0),
                 gains_p: tuple[float, float, float] = (10.0, 8.0, 3.0), e_min: float = -0.5149) -> None:
        super().__init__(daemon=True, name="level-pilot")
        self.client, self.keys, self.joystick = client, keys.RigKeys(rig), joystick
        self.gains_e, self.gains_p, self.e_min = gains_e, gains_p, e_min
        self.halt = threading.Event()
        self.errors: list[str] = []

    def _rates(self, n: int = 50) -> tuple[float, float, float, float, float]:
        tel = [t for _, t in list(self.client.telemetry)[-n:]]
        t = np.array([m.t for m in tel])
        p, e = np.array([m.y[Y_P] for m in tel]), np.array([m.y[Y_E] for m in tel])
        tc = t - t.mean()
        den = float(tc @ tc) or 1.0
        return tel[-1].t, float(p[-5:].mean()), float(tc @ (p - p.mean()) / den), float(e[-5:].mean()), \
            float(tc @ (e - e.mean()) / den)

    def run(self) -> None:
        kp, kd, ki = self.gains_e
        qp, qd, qi = self.gains_p
        ie = ip = 0.0
        e_ref = None
        last = None
        js, ff = JoystickConfig(), FeedforwardConfig()
        try:
            while not self.halt.is_set():
                time.sleep(1.0 / RATE_HZ)
                if len(self.client.telemetry) < 60:
                    continue
                t, p, pdot, e, edot = self._rates()
                dt = 0.0 if last is None else min(max(t - last, 0.0), 0.1)
                last = t
                e_ref = e if e_ref is None else min(0.0, e_ref + CLIMB * dt)
                err = e - e_ref
                ie += err * dt
                vs = -(kp * err + kd * edot + ki * ie)
                lifted = e > self.e_min + 0.06
                if lifted:
                    ip += p * dt
                vd = -(qp * p + qd * pdot + qi * ip) if lifted else 0.0
                if self.joystick:
                    x, y = undead(vd / ff.k_x, js.dead_zone), undead(vs / ff.k_y, js.dead_zone)
                    self.client.put(self.keys.joystick, {"x": x, "y": y, "held": True, "client": "level-pilot"})
                else:
                    self.client.put(self.keys.reference, {"vs_ff": float(np.clip(vs, -3.0, 3.0)),
                                                          "vd_ff": float(np.clip(vd, -1.0, 1.0)),
                                                          "client": "level-pilot"})
        except Exception as exc:     # the test reads it: a pilot that died says why
            self.errors.append(f"{type(exc).__name__}: {exc}")

    def stop(self) -> None:
        self.halt.set()
        self.join(2.0)
