"""The test source's picture: the rig drawn from its telemetry, the tick burnt in.

A three-quarter view (orthographic) of the rig to the rig file's scale, posed as the console's
scene is: the column, the arm from the counterweight to the head, the motor bar and the two
rotors' discs at :func:`plant.geometry.rig_points` (the kinematics are there). The top of the
frame carries the tick's barcode (:mod:`backend.camera.barcode`), and the tick and its loop
time are written under it for people.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from backend.camera.barcode import STRIP_HEIGHT, burn
from plant import geometry
from plant.params import HeliParams

AZIMUTH = math.radians(-60.0)      # where the view looks from, about z
ELEVATION = math.radians(18.0)     # above the table
BACKGROUND = (236, 238, 241)
ARM = (90, 95, 105)
FRONT = (235, 130, 40)
BACK = (60, 120, 220)


def rig_points(prm: HeliParams, p: float, e: float, lam: float) -> dict[str, np.ndarray]:
    """Scene positions [m] of what the picture draws for angles p, e, λ [rad] (shape (3,) each):
    ``base`` (the column's foot), ``pivot``, ``head``, ``counterweight``, ``front`` and ``back``
    (the motors on the bar)."""
    return _drawn(geometry.rig_geometry(prm), p, e, lam)


def _drawn(geo: geometry.RigGeometry, p: float, e: float, lam: float) -> dict[str, np.ndarray]:
    pts = geometry.rig_points(geo, p, e, lam)
    return {"base": pts["foot"], **{k: pts[k] for k in ("pivot", "head", "counterweight", "front", "back")}}


class RigPainter:
    """Draws frames of ``size`` (width, height) pixels for the rig ``prm``."""

    def __init__(self, prm: HeliParams, size: tuple[int, int]) -> None:
        self.prm, self.size = prm, size
        self.geo = geometry.rig_geometry(prm)
        w, h = size
        self.scale = min(w / 1.7, h / 1.15)             # pixels per metre
        self.centre = np.array([0.12, 0.0, 0.32])
        self.right = np.array([-math.sin(AZIMUTH), math.cos(AZIMUTH), 0.0])
        self.up = np.array([-math.cos(AZIMUTH) * math.sin(ELEVATION), -math.sin(AZIMUTH) * math.sin(ELEVATION),
                            math.cos(ELEVATION)])
        self.font = ImageFont.load_default(size=max(10, h // 24))
        self.small = ImageFont.load_default(size=max(9, h // 32))

    def project(self, x: np.ndarray) -> tuple[float, float]:
        """Pixel (column, row) of scene point ``x`` [m]."""
        d = x - self.centre
        w, h = self.size
        return (w / 2 + self.scale * float(d @ self.right), h * 0.58 - self.scale * float(d @ self.up))

    def frame(self, p: float, e: float, lam: float, seq: int, t: float, note: str = "") -> np.ndarray:
        """One frame (H x W x 3 uint8) of the rig at p, e, λ [rad], showing tick ``seq`` at loop time ``t`` [s]."""
        w, h = self.size
        img = Image.new("RGB", (w, h), BACKGROUND)
        d = ImageDraw.Draw(img)
        pts = _drawn(self.geo, p, e, lam)
        px = {k: self.project(v) for k, v in pts.items()}
        lw = max(2, w // 110)
        ring = [self.project(np.array([0.7 * math.cos(a), 0.7 * math.sin(a), 0.0]))
                for a in np.linspace(0, 2 * math.pi, 48)]
        d.line(ring, fill=(200, 203, 208), width=max(1, lw // 2))          # the table's reach
        d.line([px["base"], px["pivot"]], fill=ARM, width=lw * 2)
        d.line([px["counterweight"], px["head"]], fill=ARM, width=lw)
        r = max(4, int(self.scale * geometry.COUNTERWEIGHT_RADIUS))
        cx, cy = px["counterweight"]
        d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=(40, 42, 48))
        d.line([px["front"], px["back"]], fill=(45, 48, 55), width=lw)
        for name, colour in (("front", FRONT), ("back", BACK)):
            mx, my = px[name]
            rr = max(4, int(self.scale * geometry.SKETCH_ROTOR_RADIUS))
            d.ellipse([mx - rr, my - rr * 0.35, mx + rr, my + rr * 0.35], outline=colour, width=lw)
            d.ellipse([mx - lw * 1.5, my - lw * 1.5, mx + lw * 1.5, my + lw * 1.5], fill=colour)
        top = int(h * STRIP_HEIGHT) + 4
        d.text((8, top), f"tick {seq}   t = {t:.3f} s", fill=(20, 20, 20), font=self.font)
        d.text((8, h - self.small.size - 8), f"helilab test source  {note}"[:80], fill=(90, 90, 90), font=self.small)
        rgb = np.asarray(img).copy()
        burn(rgb, seq)
        return rgb
