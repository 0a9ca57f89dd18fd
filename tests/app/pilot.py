"""What a pilot's page is, as the browser tests drive it: where the stick's pad is on the screen,
whether its knob is drawn, a pointer or a finger that drags it, and the 3D view's pixels (to
see whether the camera moved)."""

from __future__ import annotations

import math

import numpy as np

from app.console.stick import pad_place


def pad_on_screen(pg) -> tuple[float, float, float]:
    """(x, y, radius) in CSS px of the pad's centre, from where the console places it."""
    w, h = pg.viewport_size["width"], pg.viewport_size["height"]
    place = pad_place(w / h)
    return (1 + place.ndc[0]) / 2 * w, (1 - place.ndc[1]) / 2 * h, place.radius * h


def knob_is_drawn(pg, cx: float, cy: float, r: float) -> bool:
    """The orange knob's pixels sit at the pad's centre (the pad really is where it is said to be)."""
    import imageio.v3 as iio

    clip = {"x": max(cx - r, 0), "y": max(cy - r, 0), "width": 2 * r, "height": 2 * r}
    rgb = iio.imread(pg.screenshot(clip=clip))[:, :, :3].astype(int)
    r_, g_, b_ = rgb[:, :, 0], rgb[:, :, 1], rgb[:, :, 2]
    mask = (r_ > 110) & (r_ > 1.5 * g_) & (g_ > 1.3 * b_)        # orange, however it is lit
    if mask.sum() < 30:
        return False
    my, mx = np.argwhere(mask).mean(axis=0)
    return math.hypot(mx - r, my - r) < 0.35 * r


class Finger:
    """Press, move and lift one pointer: the mouse, or one finger through touch events."""

    def __init__(self, pg, touch: bool) -> None:
        self.pg, self.touch = pg, touch
        self.cdp = pg.context.new_cdp_session(pg) if touch else None

    def _touch(self, kind: str, x: float | None = None, y: float | None = None) -> None:
        pts = [] if x is None else [{"x": x, "y": y}]
        self.cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": pts})

    def down(self, x: float, y: float) -> None:
        if self.touch:
            self._touch("touchStart", x, y)
        else:
            self.pg.mouse.move(x, y)
            self.pg.mouse.down()

    def move(self, x: float, y: float) -> None:
        if self.touch:
            self._touch("touchMove", x, y)
        else:
            self.pg.mouse.move(x, y)

    def up(self) -> None:
        if self.touch:
            self._touch("touchEnd")
        else:
            self.pg.mouse.up()

    def close(self) -> None:
        if self.cdp is not None:
            self.cdp.detach()


MIDDLE = {"x": 200, "y": 150, "width": 480, "height": 400}      # of a 1280x800 page's view


def view_pixels(pg, clip: dict | None = None) -> np.ndarray:
    """A part of the 3D view (by default its middle, away from the pad, the panel and the video),
    grey, as drawn."""
    import imageio.v3 as iio

    clip = clip or MIDDLE
    return iio.imread(pg.screenshot(clip=clip))[:, :, :3].astype(float).mean(axis=2)


def view_moved(before: np.ndarray, after: np.ndarray) -> float:
    """The share of the view's pixels that changed by more than a shade."""
    return float(np.mean(np.abs(after - before) > 12))
