"""The console's link to one rig over Zenoh: telemetry buffer, status, commands, configuration.

Zenoh callbacks only decode and store; the console reads snapshots at its frame rate, so the
browser never sees the raw 500 Hz stream.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import numpy as np
import zenoh

from backend.bus import keys
from backend.bus.messages import MessageError, encoding, to_json, unpack_telemetry

# columns of the telemetry buffer
COLS = ("t", "p", "e", "lam", "xp", "xpdot", "xe", "xedot", "xlam", "xlamdot",
        "p_c", "edot_c", "e_c", "lamdot_c", "vs_ff", "vd_ff", "vf", "vb", "flags", "armed")
C = {name: i for i, name in enumerate(COLS)}


class TelemetryBuffer:
    """Ring buffer of the last ``capacity`` ticks as float64 rows (see :data:`COLS`)."""

    def __init__(self, capacity: int = 60_000) -> None:
        self.data = np.zeros((capacity, len(COLS)))
        self.n = 0
        self.lock = threading.Lock()

    def append(self, row: list[float]) -> None:
        with self.lock:
            self.data[self.n % len(self.data)] = row
            self.n += 1

    def clear(self) -> None:
        with self.lock:
            self.n = 0

    def window(self, seconds: float, max_points: int = 600) -> np.ndarray:
        """The last ``seconds`` of rows in time order, decimated to at most ``max_points``."""
        with self.lock:
            n, cap = self.n, len(self.data)
            k = min(n, cap)
            if k == 0:
                return np.zeros((0, len(COLS)))
            idx = (np.arange(n - k, n)) % cap
            rows = self.data[idx].copy()
        t_end = rows[-1, 0]
        rows = rows[rows[:, 0] >= t_end - seconds]
        stride = max(1, int(np.ceil(len(rows) / max_points)))
        return rows[::-1][::stride][::-1]


class RigLink:
    """Subscriptions and commands for the rig ``rig`` on an open session."""

    def __init__(self, session: zenoh.Session, rig: str) -> None:
        self.session, self.rig = session, rig
        self.buffer = TelemetryBuffer()
        self.status: dict[str, Any] = {}
        self.health: dict[str, Any] = {}
        self.last_heard = -np.inf
        self.latest: Any = None
        self.config_version = 0
        self.replay: dict[str, Any] = {}       # replay/status: set when the rig is a replay
        self.recorder: dict[str, Any] = {}     # record/status of the rig's recorder
        self._pub_joy = session.declare_publisher(keys.joystick(rig), encoding=encoding("json", "Joystick"),
                                                  express=True)
        self._subs = [
            session.declare_subscriber(keys.telemetry(rig), self._on_telemetry),
            session.declare_subscriber(keys.status(rig), lambda s: self._json(s, "status")),
            session.declare_subscriber(keys.health(rig), lambda s: self._json(s, "health")),
            session.declare_subscriber(keys.config_changed(rig), self._on_config_changed),
            session.declare_subscriber(keys.replay_status(rig), lambda s: self._json(s, "replay")),
            session.declare_subscriber(keys.record_status(rig), lambda s: self._json(s, "recorder")),
        ]

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        try:
            tm = unpack_telemetry(sample.payload.to_bytes())
        except MessageError:
            return
        if self.latest is not None and tm.t < self.latest.t:
            self.buffer.clear()          # a replay seeked back: start the plots afresh
        self.latest = tm
        self.last_heard = time.monotonic()
        self.buffer.append([tm.t, *tm.y, *tm.xhat, *tm.r, *tm.u, tm.flags, float(tm.armed)])

    def _json(self, sample: zenoh.Sample, attr: str) -> None:
        try:
            setattr(self, attr, json.loads(sample.payload.to_bytes()))
        except ValueError:
            pass

    def _on_config_changed(self, sample: zenoh.Sample) -> None:
        try:
            self.config_version = int(json.loads(sample.payload.to_bytes()).get("version", 0))
        except (ValueError, TypeError):
            pass

    @property
    def connected(self) -> bool:
        return time.monotonic() - self.last_heard < 0.5

    # --- commands ----------------------------------------------------------------------
    def joystick(self, x: float, y: float, held: bool) -> None:
        self._pub_joy.put(to_json({"x": float(x), "y": float(y), "held": bool(held)}))

    def arm(self) -> None:
        self.session.put(keys.arm(self.rig), to_json({}), encoding=encoding("json", "Arm"))

    def kill(self) -> None:
        self.session.put(keys.kill(self.rig), to_json({}), encoding=encoding("json", "Kill"))

    @property
    def is_replay(self) -> bool:
        return bool(self.replay)

    def replay_cmd(self, **cmd: Any) -> None:
        self.session.put(keys.replay_cmd(self.rig), to_json(cmd), encoding=encoding("json", "ReplayCmd"))

    def record(self, start: bool) -> None:
        self.session.put(keys.record_cmd(self.rig), to_json({"start": True} if start else {"stop": True}),
                         encoding=encoding("json", "RecordCmd"))

    def _query(self, key: str, body: dict | None, timeout: float = 5.0) -> dict[str, Any]:
        payload = to_json(body) if body is not None else None
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            sample = reply.ok if reply.ok is not None else reply.err
            return json.loads(sample.payload.to_bytes())
        return {"ok": False, "error": {"code": "timeout", "field": "", "message": "the backend did not answer"}}

    def get_config(self) -> dict[str, Any]:
        return self._query(keys.config(self.rig), None)

    def set_config(self, patch: dict[str, Any]) -> dict[str, Any]:
        return self._query(keys.config(self.rig), {"set": patch})

    def preview(self, patch: dict[str, Any]) -> dict[str, Any]:
        return self._query(keys.design(self.rig), {"preview": patch})

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._pub_joy.undeclare()
