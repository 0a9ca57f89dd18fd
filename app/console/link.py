"""The console's link to one rig over Zenoh: telemetry buffer, status, commands, configuration.

Zenoh callbacks only decode and store; the console reads snapshots at its frame rate, so the
browser never sees the raw 500 Hz stream.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from typing import Any

import numpy as np
import zenoh

from backend.bus import keys
from backend.bus.messages import MessageError, encoding, to_json
from backend.bus.replies import LabError, ask, error_reply
from backend.bus.telemetry import COLUMNS, Telemetry, unpack_batch
from plant.io.drops import DropCounter

log = logging.getLogger(__name__)
# columns of the telemetry buffer: the telemetry message's own (y_p, xhat_edot, r_p_c, u_Vf, ...)
COLS = COLUMNS
C = {name: i for i, name in enumerate(COLS)}
MANOEUVRES = ("takeoff", "land", "cancel")
MAX_LEASE_BYTES = 65536
RESTART_SILENCE_S = 1.0        # a live rig silent this long may start its ticks again (a restart)
IDEMPOTENT = ("browsers", "input")   # lease requests asked again when not answered
RETRIES, RETRY_TIMEOUT_S = 3, 2.5


def _with_epoch(body: dict[str, Any], epoch: int | None, lease: str | None = None) -> dict[str, Any]:
    """``body`` with the lease's ``epoch`` and, when given, its ``lease`` key (the operator's writes)."""
    if epoch is None:
        return body
    return {**body, "epoch": int(epoch)} if lease is None else {**body, "epoch": int(epoch), "lease": str(lease)}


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
    """Subscriptions and commands for the rig ``rig`` on an open session; ``signin_rig``: the lab rig
    whose lease authority signs browsers in (a replay's, which has none of its own; default ``rig``)."""

    def __init__(self, session: zenoh.Session, rig: str, params: Any = None, signin_rig: str | None = None) -> None:
        self.session, self.rig = session, rig
        self.params = params                   # the rig's parameters (HeliParams), for the scene
        k = self.keys = keys.RigKeys(rig)
        self.signin_keys = keys.RigKeys(signin_rig) if signin_rig else k
        # who the loop sees sending (Zenoh puts carry no source info): one console process
        self.client_id = f"console-{os.getpid()}"
        self.drops = DropCounter(log)
        self.on_config_changed: list[Any] = []   # callbacks, each given the change message
        self.buffer = TelemetryBuffer()
        self.status: dict[str, Any] = {}
        self.health: dict[str, Any] = {}
        self.last_heard = -np.inf
        self.latest: Any = None
        self.config_version = 0
        self.replay: dict[str, Any] = {}       # replay/status: set when the rig is a replay
        self.recorder: dict[str, Any] = {}     # record/status of the rig's recorder
        self.last_change: dict[str, Any] = {}  # the last config/changed message
        self.event: dict[str, Any] = {}        # the last event message
        self.last_actor = ""                   # who armed or killed last, in words
        self.lease: dict[str, Any] = {}        # the last access/lease message (where leases are kept)
        self._sent: dict[str, tuple[str, float]] = {}   # command -> (which browser, monotonic time)
        self._pub_joy = session.declare_publisher(k.joystick, encoding=encoding("json", "Joystick"), express=True)
        self._subs = [
            session.declare_subscriber(k.telemetry_batch, self._on_batch),   # every tick, 25 messages a second
            session.declare_subscriber(k.status, lambda s: self._json(s, "status")),
            session.declare_subscriber(k.health, lambda s: self._json(s, "health")),
            session.declare_subscriber(k.config_changed, self._on_config_changed),
            session.declare_subscriber(k.replay_status, lambda s: self._json(s, "replay")),
            session.declare_subscriber(k.record_status, lambda s: self._json(s, "recorder")),
            session.declare_subscriber(k.event, self._on_event),
            session.declare_subscriber(k.key("access/lease"), self._on_lease),
        ]

    def _on_batch(self, sample: zenoh.Sample) -> None:
        try:
            ticks = unpack_batch(sample.payload.to_bytes())
        except MessageError as exc:
            self.drops.drop(self.keys.telemetry_batch, exc)
            return
        for tm in ticks:
            self._take(tm)

    def _take(self, tm: Telemetry) -> None:
        last = self.latest
        if last is not None and tm.seq <= last.seq and not self.is_replay \
                and time.monotonic() - self.last_heard < RESTART_SILENCE_S:
            # a live rig's ticks only go forward: an older one while the rig still talks is a
            # reordered or foreign sample (a restarted backend starts again after its silence)
            self.drops.drop(self.keys.telemetry_batch, MessageError(f"seq {tm.seq} after {last.seq}"))
            return
        if last is not None and tm.t < last.t:
            self.buffer.clear()          # a replay seeked back, or the backend restarted: plots afresh
        self.latest = tm
        self.last_heard = time.monotonic()
        self.buffer.append(tm.row())

    def _json(self, sample: zenoh.Sample, attr: str) -> dict[str, Any] | None:
        try:
            obj = json.loads(sample.payload.to_bytes())
            if not isinstance(obj, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            self.drops.drop(str(sample.key_expr), exc)
            return None
        setattr(self, attr, obj)
        return obj

    def _on_event(self, sample: zenoh.Sample) -> None:
        ev = self._json(sample, "event")
        name = ev.get("event") if ev else None
        if name in ("armed", "killed"):
            cmd = "arm" if name == "armed" else "kill"
            who, when = self._sent.pop(cmd, ("", -np.inf))     # one command explains one event
            by = who if time.monotonic() - when < 2.0 else "another console or client"
            self.last_actor = f"{name} by {by} at {time.strftime('%H:%M:%S')}"

    def _on_config_changed(self, sample: zenoh.Sample) -> None:
        change = self._json(sample, "last_change")
        if change is None:
            return
        try:
            self.config_version = int(change.get("version", 0))
        except (ValueError, TypeError):
            self.drops.drop(self.keys.config_changed, "version is not a number")
            return
        for callback in list(self.on_config_changed):
            callback(change)

    def _on_lease(self, sample: zenoh.Sample) -> None:
        try:
            obj = json.loads(sample.payload.to_bytes()[:MAX_LEASE_BYTES])
            epoch = obj["epoch"]
            if not isinstance(obj, dict) or not isinstance(epoch, int) or isinstance(epoch, bool) or epoch < 0:
                raise ValueError("no epoch")
            if not isinstance(obj.get("queue", []), list) or not isinstance(obj.get("operator", ""), str):
                raise ValueError("queue or operator of the wrong type")
            left = obj.get("time_left_s", 0.0)
            if isinstance(left, bool) or not isinstance(left, (int, float)) or not 0 <= left <= 86400:
                raise ValueError("time_left_s must be a finite number of seconds within 0..86400")
        except (ValueError, KeyError, TypeError) as exc:
            self.drops.drop(self.keys.key("access/lease"), exc)
            return
        self.lease = obj

    @property
    def lease_epoch(self) -> int | None:
        """The current lease's epoch, once the lease authority was heard (None: an open lab)."""
        return self.lease.get("epoch") if self.lease else None

    @property
    def connected(self) -> bool:
        return time.monotonic() - self.last_heard < 0.5

    # --- commands ----------------------------------------------------------------------
    # Each command carries ``epoch`` (the lease it is sent under) and ``lease`` (that lease's key,
    # which the lease authority gives its operator) when given: where the rig obeys leases, it
    # takes commands of the current lease's holder only.
    def joystick(self, x: float, y: float, held: bool, epoch: int | None = None, lease: str | None = None) -> None:
        """Put one stick message; axes outside [-1, 1] are clipped, non-finite ones sent as 0."""
        ax = [min(max(float(v), -1.0), 1.0) if np.isfinite(v) else 0.0 for v in (x, y)]
        self._pub_joy.put(to_json(_with_epoch({"x": ax[0], "y": ax[1], "client": self.client_id,
                                               "held": bool(held) and all(map(np.isfinite, (x, y)))}, epoch, lease)))

    def arm(self, who: str = "this console", epoch: int | None = None, lease: str | None = None) -> None:
        self._sent["arm"] = (who, time.monotonic())
        self.session.put(self.keys.arm, to_json(_with_epoch({}, epoch, lease)), encoding=encoding("json", "Arm"))

    def kill(self, who: str = "this console", epoch: int | None = None) -> None:
        self._sent["kill"] = (who, time.monotonic())
        self.session.put(self.keys.kill, to_json(_with_epoch({}, epoch)), encoding=encoding("json", "Kill"))

    def manoeuvre(self, name: str, epoch: int | None = None, lease: str | None = None) -> None:
        """Ask the backend to fly a scripted manoeuvre: ``takeoff``, ``land`` or ``cancel``."""
        if name not in MANOEUVRES:
            raise ValueError(f"manoeuvre must be one of {', '.join(MANOEUVRES)}, got {name!r}")
        self.session.put(self.keys.manoeuvre, to_json(_with_epoch({"name": name}, epoch, lease)),
                         encoding=encoding("json", "Manoeuvre"))

    @property
    def is_replay(self) -> bool:
        return bool(self.replay)

    def replay_cmd(self, **cmd: Any) -> None:
        self.session.put(self.keys.replay_cmd, to_json(cmd), encoding=encoding("json", "ReplayCmd"))

    def record(self, start: bool, epoch: int | None = None, lease: str | None = None) -> None:
        self.session.put(self.keys.record_cmd, to_json(_with_epoch({"start": True} if start else {"stop": True},
                                                                   epoch, lease)), encoding=encoding("json", "RecordCmd"))

    def _query(self, key: str, body: dict | None, timeout: float = 5.0,
               who: str = "the backend") -> dict[str, Any]:
        """The answer to a query, or its refusal as the bus's one error reply (never raises)."""
        try:
            return ask(self.session, key, body, timeout, who)
        except LabError as exc:
            if exc.code in ("timeout", "reply"):
                log.warning("%s: %s", key, exc.message)
            return error_reply(exc)

    # --- the lease authority (helilab access) -------------------------------------------
    def signin(self, body: dict[str, Any]) -> dict[str, Any]:
        """``access/signin``: ``name``/``password``, ``invite``, ``resume`` or ``signout``."""
        # a password's hash is the sign-in's cost by design (about 2 s on a loaded machine)
        return self._query(self.signin_keys.key("access/signin"), body, timeout=15.0, who="the lease authority")

    def request(self, token: str, do: str, **extra: Any) -> dict[str, Any]:
        """``access/request``: ``join``, ``leave``, ``input``, ``browsers``, ``end``, ``extend``, ``hand_to``,
        ``kill`` or ``audit``, with this user's session token. A replay rig has no leases: nothing is
        asked, the answer is a refusal."""
        if self.rig.startswith(keys.REPLAY_PREFIX):
            return error_reply(LabError("a replay has no lease", code="replay"))
        body = {"token": token, "do": do, **extra}
        if do not in IDEMPOTENT:
            return self._query(self.keys.key("access/request"), body, who="the lease authority")
        # presence and input change nothing when sent twice: asked again, briefly, when not answered
        for attempt in range(RETRIES):
            reply = self._query(self.keys.key("access/request"), body, timeout=RETRY_TIMEOUT_S,
                                who="the lease authority")
            if reply.get("ok") or (reply.get("error") or {}).get("code") != "timeout":
                return reply
        return reply

    def get_config(self) -> dict[str, Any]:
        return self._query(self.keys.config, None)

    def calibration(self, body: dict[str, Any], epoch: int | None = None, lease: str | None = None) -> dict[str, Any]:
        """One request to the calibration wizard's backend (``helilab/<rig>/calibration``)."""
        return self._query(self.keys.calibration, _with_epoch(body, epoch, lease),
                           who="no backend answers calibration requests: the backend")

    def set_config(self, patch: dict[str, Any], epoch: int | None = None, lease: str | None = None) -> dict[str, Any]:
        """Apply ``patch`` (``config/set``: the lease holder's, where leases are enforced)."""
        return self._query(self.keys.config_set, _with_epoch({"set": patch}, epoch, lease))

    def preview(self, patch: dict[str, Any]) -> dict[str, Any]:
        return self._query(self.keys.design, {"preview": patch})

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._pub_joy.undeclare()
