"""The status bar's content: one coloured badge per state, in words (no glyph needs an emoji font).

Pure functions of what the link heard (status, health, the latest telemetry flags, replay and
recorder state), so they are tested without a browser.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any

from backend.control.faults import F_DEADMAN, F_KILLED, F_NON_FINITE, F_PLANT_TIMEOUT, F_SATURATED

SOFT_MARGIN = math.radians(5.0)    # the backend's soft limits sit 5 deg inside the stops

COLOURS = {   # badge name -> (background, text)
    "armed": ("#1e8e3e", "#fff"), "disarmed": ("#5f6368", "#fff"), "killed": ("#c5221f", "#fff"),
    "fault": ("#e8710a", "#fff"), "deadman": ("#f9ab00", "#202124"), "saturating": ("#a142f4", "#fff"),
    "soft limit": ("#fbbc04", "#202124"), "replay": ("#1a73e8", "#fff"), "recording": ("#d93025", "#fff"),
    "manoeuvre": ("#12b5cb", "#202124"), "no telemetry": ("#202124", "#fff"),
}


@dataclass(frozen=True)
class Badge:
    """One state shown in the bar: ``kind`` picks the colour, ``text`` is what is read."""

    kind: str
    text: str


@dataclass(frozen=True)
class Limits:
    """Where the soft limits start: elevation top [rad] and pitch [rad] (from the rig file)."""

    e_top: float
    pitch: float


def badges(status: dict[str, Any], flags: int, connected: bool, replay: dict[str, Any],
           recorder: dict[str, Any], y: tuple[float, float, float] | None, limits: Limits) -> list[Badge]:
    """The bar's badges, most important first.

    ``y`` is the latest measured (p, e, λ) [rad] or None; ``flags`` the telemetry fault bits.
    """
    out: list[Badge] = []
    if replay:
        t, dur = _num(replay.get("t")), _num(replay.get("duration"))
        state = "paused" if replay.get("paused") else ("ended" if t >= dur else "playing")
        out.append(Badge("replay", f"REPLAY {state} {t:.1f} / {dur:.1f} s"))
    if not connected:
        out.append(Badge("no telemetry", "NO TELEMETRY"))
        return out
    if flags & F_KILLED:
        out.append(Badge("killed", "KILLED"))
    elif status.get("armed"):
        out.append(Badge("armed", "ARMED"))
    else:
        out.append(Badge("disarmed", "DISARMED"))
    faults = [n for bit, n in ((F_NON_FINITE, "non-finite"), (F_PLANT_TIMEOUT, "plant timeout")) if flags & bit]
    if faults:
        out.append(Badge("fault", "FAULT " + ", ".join(faults)))
    if flags & F_DEADMAN:
        out.append(Badge("deadman", "DEADMAN holding hover"))
    if flags & F_SATURATED:
        out.append(Badge("saturating", "SATURATING"))
    if y is not None and (y[1] >= limits.e_top or abs(y[0]) >= limits.pitch):
        out.append(Badge("soft limit", "SOFT LIMIT"))
    man = status.get("manoeuvre")
    if isinstance(man, str) and man:
        out.append(Badge("manoeuvre", f"MANOEUVRE {man[:20]}"))
    if recorder.get("recording"):
        out.append(Badge("recording", "RECORDING"))
    return out


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else 0.0


def bar_html(items: list[Badge], detail: str) -> str:
    """The bar as HTML: the badges, then one line of detail (mode, rate, last arm or kill)."""
    spans = []
    for b in items:
        bg, fg = COLOURS[b.kind]
        spans.append(f'<span data-badge="{b.kind}" style="background:{bg};color:{fg};padding:2px 7px;'
                     f'border-radius:4px;margin:0 4px 4px 0;display:inline-block;font-weight:600;'
                     f'font:600 13px sans-serif">{html.escape(b.text)}</span>')
    return (f'<div class="helilab-status" style="line-height:1.6">{"".join(spans)}'
            f'<div style="font:12px sans-serif;color:#444">{html.escape(detail)}</div></div>')
