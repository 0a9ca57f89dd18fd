"""The test source's picture: the rig drawn from its telemetry, the tick burnt in.

A three-quarter view (orthographic) of the rig to the rig file's scale, posed as the console's
scene is (z up, the table at z = 0, the arm along +x at λ = 0, elevation about −y, pitch about
the arm):

.. math::

    x_{head} = c + R_z(\\lambda)\\,R_y(-e)\\,(l_h, 0, 0)^T, \\qquad
    x_{motor} = x_{head} \\pm R_z(\\lambda)\\,R_y(-e)\\,R_x(p)\\,(0, l_p, 0)^T

with the elevation axis at c = (0, 0, l_h sin e_off + 0.06). The top of the frame carries the
tick's barcode (:mod:`backend.camera.barcode`), and the tick and its loop time are written
under it for people.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from backend.camera.barcode import STRIP_HEIGHT, burn
from plant.params import HeliParams

AZIMUTH = math.radians(-60.0)      # where the view looks from, about z
ELEVATION = math.radians(18.0)     # above the table
BACKGROUND = (236, 238, 241)
ARM = (90, 95, 105)
FRONT = (235, 130, 40)
BACK = (60, 120, 220)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rig_points(prm: HeliParams, p: float, e: float, lam: float) -> dict[str, np.ndarray]:
    """Scene positions [m] of the rig's joints and ends for angles p, e, λ [rad] (shape (3,) each)."""
    pivot = np.array([0.0, 0.0, prm.l_h * math.sin(prm.e_off) + 0.06])
    arm = _rz(lam) @ _ry(-e)
    head = pivot + arm @ np.array([prm.l_h, 0.0, 0.0])
    bar = arm @ _rx(p) @ np.array([0.0, prm.l_p, 0.0])
    return {"base": np.zeros(3), "pivot": pivot, "head": head, "counterweight": pivot - arm @ np.array([prm.l_c, 0, 0]),
            "front": head + bar, "back": head - bar}


class RigPainter:
    """Draws frames of ``size`` (width, height) pixels for the rig ``prm``."""

    def __init__(self, prm: HeliParams, size: tuple[int, int]) -> None:
        self.prm, self.size = prm, size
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
        pts = rig_points(self.prm, p, e, lam)
        px = {k: self.project(v) for k, v in pts.items()}
        lw = max(2, w // 110)
        ring = [self.project(np.array([0.7 * math.cos(a), 0.7 * math.sin(a), 0.0]))
                for a in np.linspace(0, 2 * math.pi, 48)]
        d.line(ring, fill=(200, 203, 208), width=max(1, lw // 2))          # the table's reach
        d.line([px["base"], px["pivot"]], fill=ARM, width=lw * 2)
        d.line([px["counterweight"], px["head"]], fill=ARM, width=lw)
        r = max(4, int(self.scale * 0.05))
        cx, cy = px["counterweight"]
        d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=(40, 42, 48))
        d.line([px["front"], px["back"]], fill=(45, 48, 55), width=lw)
        for name, colour in (("front", FRONT), ("back", BACK)):
            mx, my = px[name]
            rr = max(4, int(self.scale * 0.1))
            d.ellipse([mx - rr, my - rr * 0.35, mx + rr, my + rr * 0.35], outline=colour, width=lw)
            d.ellipse([mx - lw * 1.5, my - lw * 1.5, mx + lw * 1.5, my + lw * 1.5], fill=colour)
        top = int(h * STRIP_HEIGHT) + 4
        d.text((8, top), f"tick {seq}   t = {t:.3f} s", fill=(20, 20, 20), font=self.font)
        d.text((8, h - self.small.size - 8), f"helilab test source  {note}"[:80], fill=(90, 90, 90), font=self.small)
        rgb = np.asarray(img).copy()
        burn(rgb, seq)
        return rgb
