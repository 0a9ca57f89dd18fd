"""A replay rig's position as Foxglove playback: requests to ``replay/cmd``, states from ``replay/status``.

A replay's status (``{"t", "duration", "paused", "speed"}``, seconds into the recording) maps
to Foxglove's timeline as ``t0 + t`` [ns], ``t0`` being the start of the served range. The reply
to a playback request is the state the request leads to (:func:`after`), as the replay applies
it (:meth:`backend.recording.replay.Replay.command`): paused or playing as asked, at the asked
speed (within the replay's range), at the seek's position when it seeks, from the start when
Play is asked at the end. The replay's own status then confirms it (or corrects it, in the
state the server broadcasts when a status differs from the last one told).
"""

from __future__ import annotations

import math
from typing import Any

from foxglove.websocket import PlaybackState, PlaybackStatus

SPEED_RANGE = (0.1, 10.0)          # the replay's (backend.recording.replay)
AHEAD_MAX_S = 0.2                   # the status comes at 10 Hz: between two, at most this far ahead


def status_ok(status: Any) -> bool:
    """A ``replay/status`` from the bus with finite numbers where the server reads them."""
    if not isinstance(status, dict) or not isinstance(status.get("paused", False), bool):
        return False
    vals = [status.get(k, 0.0) for k in ("t", "duration", "speed")]
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals)


def position(status: dict[str, Any], since_s: float) -> float:
    """The replay's position [s] ``since_s`` seconds of wall time after ``status`` was reported."""
    pos = float(status.get("t", 0.0))
    if not status.get("paused", False):
        ahead = min(AHEAD_MAX_S, max(0.0, since_s)) * float(status.get("speed", 1.0))
        pos = min(pos + ahead, float(status.get("duration", pos)))
    return pos


def command(status: dict[str, Any], t0: int, pause: bool, speed: float, seek_ns: int | None) -> dict[str, Any]:
    """The ``replay/cmd`` of a Foxglove playback request (speed and seek clamped to the replay's ranges)."""
    cmd: dict[str, Any] = {"pause": bool(pause), "speed": min(SPEED_RANGE[1], max(SPEED_RANGE[0], float(speed)))}
    if seek_ns is not None:
        cmd["seek"] = min(float(status.get("duration", 0.0)), max(0.0, (seek_ns - t0) / 1e9))
    return cmd


def after(status: dict[str, Any], cmd: dict[str, Any], now_t: float) -> dict[str, Any]:
    """The status ``cmd`` leads to, from ``status`` at position ``now_t`` [s]."""
    duration = float(status.get("duration", 0.0))
    t = float(cmd["seek"]) if "seek" in cmd else now_t
    if not cmd["pause"] and "seek" not in cmd and t >= duration:
        t = 0.0                                        # Play at the end starts again
    return {**status, "t": t, "paused": cmd["pause"], "speed": cmd["speed"]}


def status_of(status: dict[str, Any]) -> PlaybackStatus:
    """Ended at the end, else paused or playing."""
    if float(status.get("t", 0.0)) >= float(status.get("duration", 0.0)) > 0:
        return PlaybackStatus.Ended
    return PlaybackStatus.Paused if status.get("paused") else PlaybackStatus.Playing


def state(status: dict[str, Any], t0: int, request_id: str | None, did_seek: bool) -> PlaybackState:
    """``status`` as Foxglove's playback state (``request_id``: the request it answers, if any)."""
    return PlaybackState(status=status_of(status), current_time=t0 + int(float(status.get("t", 0.0)) * 1e9),
                         playback_speed=float(status.get("speed", 1.0)), did_seek=did_seek, request_id=request_id)


def agrees(predicted: dict[str, Any], status: dict[str, Any], elapsed_s: float, seeked: bool) -> bool:
    """Whether ``status``, ``elapsed_s`` after a request predicted ``predicted``, shows the request applied:
    the same status and speed, and after a seek a position at the target or moved on from it."""
    if status_of(predicted) != status_of(status) or float(predicted["speed"]) != float(status.get("speed", 1.0)):
        return False
    if not seeked:
        return True
    moved = float(status.get("t", 0.0)) - float(predicted["t"])
    reach = 0.0 if predicted.get("paused") else max(0.0, elapsed_s) * float(predicted["speed"])
    return -0.05 <= moved <= reach + 0.25


def change(told: dict[str, Any] | None, status: dict[str, Any]) -> tuple[bool, bool]:
    """(whether ``status`` is news against the last state ``told``, whether it is a seek).

    News: another status (playing, paused, ended) or speed, or a jump in position: any move
    while paused, backwards, or further ahead than the 10 Hz reports' step at that speed.
    """
    if told is None:
        return True, False
    seek = _jumped(float(told.get("t", 0.0)), float(status.get("t", 0.0)), bool(told.get("paused")),
                   float(told.get("speed", 1.0)))
    other = status_of(told) != status_of(status) or float(told.get("speed", 1.0)) != float(status.get("speed", 1.0))
    return other or seek, seek


def _jumped(t_was: float, t: float, paused: bool, speed: float) -> bool:
    if paused:                 # a pause lands up to one report's step from the estimate
        return abs(t - t_was) > AHEAD_MAX_S * speed + 0.05
    return t < t_was - 0.05 or t > t_was + 2 * AHEAD_MAX_S * speed + 0.05
