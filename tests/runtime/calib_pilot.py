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


class LevelLaw:
    """The pilot's law: V_s (about the file's V_s*) and V_d [V] from the measured p, e and their rates."""

    def __init__(self, gains_e: tuple[float, float, float] = (15.0, 23.0, 4.0),
                 gains_p: tuple[float, float, float] = (10.0, 8.0, 3.0), e_min: float = -0.5149) -> None:
        self.gains_e, self.gains_p, self.e_min = gains_e, gains_p, e_min
        self.ie = self.ip = 0.0
        self.e_ref: float | None = None
        self.last: float | None = None

    def command(self, t: float, p: float, pdot: float, e: float, edot: float) -> tuple[float, float]:
        kp, kd, ki = self.gains_e
        qp, qd, qi = self.gains_p
        dt = 0.0 if self.last is None else min(max(t - self.last, 0.0), 0.1)
        self.last = t
        self.e_ref = e if self.e_ref is None else min(0.0, self.e_ref + CLIMB * dt)
        err = e - self.e_ref
        self.ie += err * dt
        vs = -(kp * err + kd * edot + ki * self.ie)
        if e < self.e_min + 0.06:          # on the table: the pitch is held there
            return float(np.clip(vs, -3.0, 3.0)), 0.0
        self.ip += p * dt
        vd = -(qp * p + qd * pdot + qi * self.ip)
        return float(np.clip(vs, -3.0, 3.0)), float(np.clip(vd, -1.0, 1.0))


def line_fit(t: np.ndarray, p: np.ndarray, e: np.ndarray) -> tuple[float, float, float, float]:
    """(p, pdot, e, edot) from the last readings: means of the newest five, slopes of a line fit."""
    tc = t - t.mean()
    den = float(tc @ tc) or 1.0
    return (float(p[-5:].mean()), float(tc @ (p - p.mean()) / den), float(e[-5:].mean()),
            float(tc @ (e - e.mean()) / den))


class LevelPilot(threading.Thread):
    """Holds e = 0 and p = 0 on a feed-forward rig over the bus; ``client`` is a tests.labproc.Client."""

    def __init__(self, client, rig: str = "default", joystick: bool = False, e_min: float = -0.5149) -> None:
        super().__init__(daemon=True, name="level-pilot")
        self.client, self.keys, self.joystick = client, keys.RigKeys(rig), joystick
        self.law = LevelLaw(e_min=e_min)
        self.halt = threading.Event()
        self.errors: list[str] = []

    def run(self) -> None:
        js, ff = JoystickConfig(), FeedforwardConfig()
        try:
            while not self.halt.is_set():
                time.sleep(1.0 / RATE_HZ)
                tel = [t for _, t in list(self.client.telemetry)[-50:]]
                if len(tel) < 50:
                    continue
                t = np.array([m.t for m in tel])
                p, pdot, e, edot = line_fit(t, np.array([m.y[Y_P] for m in tel]), np.array([m.y[Y_E] for m in tel]))
                vs, vd = self.law.command(float(t[-1]), p, pdot, e, edot)
                if self.joystick:
                    x, y = undead(vd / ff.k_x, js.dead_zone), undead(vs / ff.k_y, js.dead_zone)
                    self.client.put(self.keys.joystick, {"x": x, "y": y, "held": True, "client": "level-pilot"})
                else:
                    self.client.put(self.keys.reference, {"vs_ff": vs, "vd_ff": vd, "client": "level-pilot"})
        except Exception as exc:     # the test reads it: a pilot that died says why
            self.errors.append(f"{type(exc).__name__}: {exc}")

    def stop(self) -> None:
        self.halt.set()
        self.join(2.0)


def calibrate_offline(rig, truth, pitch_bias: float, noise: float, seed: int, need_s: float = 15.0,
                      settle_s: float = 10.0, limit_s: float = 120.0) -> dict[str, float]:
    """Fly the pilot's law on the pipeline and the simulated truth, faster than real time, and
    measure as the wizard does: ``{"v_s_star": .., "v_d_trim": ..}`` from the backend's own code."""
    from backend.control.config import load_config
    from backend.control.designs import design_lab
    from backend.control.pipeline import Pipeline
    from backend.control.signals import R_VD, R_VS
    from backend.runtime.hover_fit import Measurement
    from plant.io.sim_plant import SimPlant
    from plant.sim.simulator import SimConfig

    design = design_lab(rig, load_config().updated({"mode": "feedforward"}))
    dt = design.dt
    plant = SimPlant(rig, dt, SimConfig(truth=truth, pitch_bias=pitch_bias, noise_std=(noise,) * 3, seed=seed))
    pipe = Pipeline(design)
    pipe.arm()
    law = LevelLaw(e_min=rig.e_min)
    hist = np.zeros((50, 3))
    rows: list[tuple] = []
    out: dict[str, float] = {}
    meas = None
    vs = vd = 0.0
    r = np.zeros(6)
    for k in range(int(limit_s / dt)):
        t = k * dt
        y = plant.read()
        hist[k % 50] = (t, y[Y_P], y[Y_E])
        if k >= 50 and k % 5 == 0:
            h = hist[np.argsort(hist[:, 0])]
            vs, vd = law.command(t, *line_fit(h[:, 0], h[:, 1], h[:, 2]))
        r[R_VS], r[R_VD] = vs, vd
        tick = pipe.tick(y, r)
        plant.write(tick.volts)
        vf, vb = tick.volts
        rows.append((t, y[Y_P], y[Y_E], 0.0, vf + vb, vf - vb, 1.0))
        if t >= settle_s and meas is None:
            step = "hover" if "v_s_star" not in out else "trim"
            meas, rows = Measurement(step, need_s, t), []
        if meas is not None and len(rows) >= 250:
            meas.feed(np.array(rows), 1.0 / dt)
            rows = [row for row in rows if row[0] >= meas.done_t]     # the block still filling
            if not meas.running:
                out["v_s_star" if meas.step == "hover" else "v_d_trim"] = meas.result()["value"]
                meas = None
                if len(out) == 2:
                    return out
                settle_s = t
    raise AssertionError(f"the offline calibration did not finish in {limit_s} s: {out}")
