"""The calibration wizard's backend: zero the encoders at rest, measure V_s* and the pitch trim in
hover, review and save the rig file; behind the ``helilab/<rig>/calibration`` queryable.

The measuring runs in the configuration service's process, never in the loop, from the loop's
telemetry (:mod:`backend.runtime.hover_fit`: half-second blocks, a line fitted to p and e in each,
V_s and V_d averaged over the level ones); a saved calibration's design reaches the loop exactly
as a configuration change does.

Requests (JSON objects, at most :data:`~backend.bus.messages.MAX_QUERY_BYTES`), ``do`` one of:

=========  ==============================================================  ===================
``do``     what                                                            refused (code)
=========  ==============================================================  ===================
state      the wizard's state (also an empty payload)                      —
zero       zero the encoders, then check the reading is steady for 1 s     ``armed``, ``moving``
measure    ``step`` ``hover`` or ``trim``, until ``seconds`` (2-120) of    ``not_flying``,
           level blocks                                                    ``mode``
stop       end the running measurement, keeping what it measured           —
review     old and new rig side by side: K_f, K1-K3, LQR and LQR + I K     ``not_measured``
save       ``who`` (1-64 plain characters): write the rig file, reload     ``armed``,
           the design between two ticks, publish the change                ``not_measured``,
                                                                           ``rig_file``
reset      forget every step's result                                      —
=========  ==============================================================  ===================

Bad payloads get ``malformed``; where leases are enforced every request but ``state`` must
carry the lease's ``epoch`` and ``lease`` key (``no_lease``). Replies: ``{"ok": true, "state": {...}}`` (and
``review`` for review and save), or the bus's one error reply (:func:`backend.bus.replies.error_reply`,
through ``reply_err``) ``{"ok": false, "error": {"code", "field", "message"}}``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from datetime import datetime, timezone
from typing import Any, Callable

import numpy as np

from backend.bus.messages import MessageError
from backend.bus.telemetry import unpack_telemetry
from backend.errors import LabError
from backend.runtime.hover_fit import COL_E, COL_LAM, COL_P, COL_T, Measurement, review_of
from plant.params import HeliParams, RigFileError
from plant.rigfile import check_who, write_calibration
from plant.signals import VB, VF, Y_E, Y_LAM, Y_P

log = logging.getLogger(__name__)

REST_S = 1.0                        # s of readings after zeroing (and before: not moving)
REST_RATE = 0.01                    # rad/s: a slower slope over REST_S is "not moving"
STEADY_STD = math.radians(0.25)     # rad: a steady reading's spread, at most
SECONDS = (2.0, 120.0)              # range of a measurement's level seconds
DEFAULT_SECONDS = 15.0
STALE_S = 1.0                       # s without telemetry: the wizard cannot tell what the rig does
BUFFER_S = 30.0                     # telemetry kept [s of loop time]
FF = "feedforward"
STEP_ENTRY = {"hover": "v_s_star", "trim": "v_d_trim"}


class CalibrationError(LabError, ValueError):
    """A refused request: ``code`` and ``field`` as the configuration service's errors."""

    code = "malformed"

    def __init__(self, code: str, message: str, field: str = "") -> None:
        super().__init__(message[:400], field, code)


class Calibrator:
    """The wizard's state and requests; fed telemetry by the service's subscriber.

    Parameters
    ----------
    service : the configuration service (``design``, ``design_for(params)``, ``install(design, patch)``,
        ``loop_request(kind)``, ``lease``: a :class:`~backend.bus.commands.LeaseCheck`, or None)
    rig_file : the rig file a save writes
    event : publishes an event message (dict) on the rig's ``event`` key
    """

    def __init__(self, service: Any, rig_file: str, event: Callable[[dict[str, Any]], None]) -> None:
        self.service, self.rig_file, self.event = service, rig_file, event
        self.rate_hz = service.design.config.rate_hz
        n = int(BUFFER_S * self.rate_hz) + 1
        self._rows = np.zeros((n, 7))
        self._n = 0
        self._lock = threading.Lock()         # the ring buffer
        self._req_lock = threading.Lock()     # one request at a time
        self.armed = False
        self.mode = ""
        self.last_heard = -math.inf
        self.steps: dict[str, Any] = {"rest": {}, "hover": {}, "trim": {}}
        self.measuring: Measurement | None = None
        self._rest_check: tuple[float, float] | None = None   # (loop time zeroed, wall time) awaiting the check
        self.saved: dict[str, Any] = {}

    # --- telemetry (a Zenoh thread: decode and store) -----------------------------------
    def on_telemetry(self, payload: bytes) -> None:
        try:
            tm = unpack_telemetry(payload)
        except MessageError:
            return
        ok = 1.0 if (tm.armed and tm.mode == FF) else 0.0
        row = (tm.t, tm.y[Y_P], tm.y[Y_E], tm.y[Y_LAM], tm.u[VF] + tm.u[VB], tm.u[VF] - tm.u[VB], ok)
        with self._lock:
            self._rows[self._n % len(self._rows)] = row
            self._n += 1
            self.armed = bool(tm.armed)
            self.mode = str(tm.mode)
        self.last_heard = time.monotonic()

    def rows(self, seconds: float = BUFFER_S) -> np.ndarray:
        """The last ``seconds`` of telemetry rows in time order, shape (k, 7)."""
        with self._lock:
            k = min(self._n, len(self._rows))
            idx = np.arange(self._n - k, self._n) % len(self._rows)
            rows = self._rows[idx].copy()
        if len(rows):
            rows = rows[rows[:, COL_T] >= rows[-1, COL_T] - seconds]
        return rows

    def tick(self) -> None:
        """The service's few-times-a-second call: fit what came since (between requests)."""
        with self._req_lock:
            self.update()

    def update(self) -> None:
        """Fit what came since the last update."""
        m = self.measuring
        if m is not None and m.running:
            m.feed(self.rows(), self.rate_hz)
            self.steps[m.step] = m.result()
        if self._rest_check is not None:
            t_zero, _ = self._rest_check
            rows = self.rows()
            rows = rows[rows[:, COL_T] > t_zero + 2 / self.rate_hz]
            if len(rows) and rows[-1, COL_T] - rows[0, COL_T] >= REST_S:
                self._rest_check = None
                self.steps["rest"].update(self._reading(rows), checking=False)

    def _reading(self, rows: np.ndarray) -> dict[str, Any]:
        prm = self.service.design.params
        mean = {n: float(np.degrees(rows[:, c].mean())) for n, c in (("p", COL_P), ("e", COL_E), ("lam", COL_LAM))}
        spread = {n: float(np.degrees(rows[:, c].std())) for n, c in (("p", COL_P), ("e", COL_E), ("lam", COL_LAM))}
        at_rest = abs(mean["e"] + math.degrees(prm.e_off)) < 0.5 and abs(mean["lam"]) < 0.5
        steady = max(spread.values()) < math.degrees(STEADY_STD)
        return {"reading_deg": mean, "spread_deg": spread, "steady": bool(steady and at_rest)}

    # --- requests --------------------------------------------------------------------------
    def answer(self, body: dict[str, Any]) -> dict[str, Any]:
        """The reply to one decoded request (raises :class:`CalibrationError` for a refusal)."""
        do = body.get("do", "state")
        known = {"do", "step", "seconds", "who", "epoch", "lease"}
        if not isinstance(do, str) or set(body) - known:
            raise CalibrationError("malformed", f"calibration: expected keys among {sorted(known)}, "
                                   f"got {sorted(body)[:8]}")
        handler = getattr(self, f"_do_{do}", None) if do.isidentifier() else None
        if handler is None:
            raise CalibrationError("malformed", f"calibration: unknown request {do[:40]!r}", "do")
        lease = self.service.lease
        why = lease.refusal(body.get("epoch"), body.get("lease")) if do != "state" and lease is not None else ""
        if why:
            raise CalibrationError("no_lease", f"only the holder of the rig's lease may calibrate: {why}", "lease")
        with self._req_lock:
            self.update()
            extra = handler(body) or {}
            return {"ok": True, "state": self.state(), **extra}

    def state(self) -> dict[str, Any]:
        prm = self.service.design.params
        m = self.measuring
        return {"steps": self.steps, "measuring": m.step if m is not None and m.running else "",
                "armed": self.armed, "fresh": time.monotonic() - self.last_heard < STALE_S,
                "rig_file": self.rig_file.rsplit("/", 1)[-1], "saved": self.saved,
                "current": {"v_s_star": prm.v_s_star, "v_d_trim": prm.v_d_trim, "e_off_deg": math.degrees(prm.e_off)}}

    def _do_state(self, body: dict[str, Any]) -> None:
        return None

    def _need_telemetry(self) -> None:
        if time.monotonic() - self.last_heard > STALE_S:
            raise CalibrationError("no_telemetry", f"no telemetry from the rig for {STALE_S:g} s")

    def _do_zero(self, body: dict[str, Any]) -> None:
        self._need_telemetry()
        if self.armed:
            raise CalibrationError("armed", "the rig is armed: land, disarm and rest the arm on the table first")
        rows = self.rows(REST_S)
        if len(rows) > 1 and rows[-1, COL_T] - rows[0, COL_T] >= 0.9 * REST_S:
            for name, col in (("p", COL_P), ("e", COL_E), ("lam", COL_LAM)):
                t = rows[:, COL_T] - rows[:, COL_T].mean()
                rate = float(t @ (rows[:, col] - rows[:, col].mean()) / (t @ t))
                if abs(rate) > REST_RATE:
                    raise CalibrationError("moving", f"the arm is moving ({name} at {rate:+.3f} rad/s): "
                                           "let it rest on the table")
        else:
            raise CalibrationError("no_telemetry", "not enough telemetry yet to tell the arm is resting")
        kind, seq, message = self.service.loop_request("zero")
        if kind != "zeroed":
            raise CalibrationError("armed" if "armed" in str(message) else "plant", str(message))
        self.steps["rest"] = {"zeroed": True, "at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                              "checking": True, "zeroed_seq": seq}
        self._rest_check = (seq / self.rate_hz, time.monotonic())
        self.event({"event": "encoders_zeroed", "by": "calibration", "seq": seq})

    def _do_measure(self, body: dict[str, Any]) -> None:
        step = body.get("step")
        if step not in STEP_ENTRY:
            raise CalibrationError("malformed", f"measure: step must be one of {list(STEP_ENTRY)}", "step")
        seconds = body.get("seconds", DEFAULT_SECONDS)
        if type(seconds) not in (int, float) or not (SECONDS[0] <= seconds <= SECONDS[1]):
            raise CalibrationError("malformed", f"measure: seconds must be a number in [{SECONDS[0]:g}, "
                                   f"{SECONDS[1]:g}]", "seconds")
        self._need_telemetry()
        if not self.armed:
            raise CalibrationError("not_flying", "arm and fly the rig first: the measurement needs it in the air")
        if self.mode != FF:
            raise CalibrationError("mode", "switch the controller to feed-forward (Part 1) first: the wizard "
                                   "reads the volts the operator holds it level with")
        rows = self.rows(0.1)
        self.measuring = Measurement(step, float(seconds), float(rows[-1, COL_T]) if len(rows) else 0.0)
        self.steps[step] = self.measuring.result()

    def _do_stop(self, body: dict[str, Any]) -> None:
        if self.measuring is not None and self.measuring.running:
            self.measuring.running = False
            self.steps[self.measuring.step] = self.measuring.result()

    def _do_reset(self, body: dict[str, Any]) -> None:
        self.measuring, self._rest_check = None, None
        self.steps = {"rest": {}, "hover": {}, "trim": {}}

    def _proposed(self) -> dict[str, float]:
        """The measured entries, rounded as they would be written: raises ``not_measured`` if none."""
        out = {}
        for step, entry in STEP_ENTRY.items():
            res = self.steps.get(step, {})
            if "value" in res and not res.get("running") and res.get("blocks", 0) >= 2:
                out[entry] = round(float(res["value"]), 4)
        if not out:
            raise CalibrationError("not_measured", "measure the hover (and the pitch trim) before a review")
        return out

    def _do_review(self, body: dict[str, Any]) -> dict[str, Any]:
        proposed = self._proposed()
        old = self.service.design
        try:
            new = self.service.design_for(_with(old.params, proposed))
        except (RigFileError, ValueError) as exc:
            raise CalibrationError("rig_file", f"the measured values do not make a rig: {exc}") from None
        return {"review": {"old": review_of(old), "new": review_of(new), "entries": list(proposed)}}

    def _do_save(self, body: dict[str, Any]) -> dict[str, Any]:
        who = body.get("who")
        try:
            who = check_who(who)
        except RigFileError as exc:
            raise CalibrationError("malformed", str(exc), "who") from None
        self._need_telemetry()
        if self.armed:
            raise CalibrationError("armed", "the rig is armed: land and disarm before saving a calibration")
        proposed = self._proposed()
        old = self.service.design
        try:
            new_params, backup = write_calibration(self.rig_file, proposed, who)
            if new_params.name != old.params.name:
                log.warning("the rig file's name changed to %r: the bus keeps %r", new_params.name, old.params.name)
            design = self.service.design_for(new_params)
        except RigFileError as exc:
            raise CalibrationError("rig_file", str(exc)) from None
        try:
            reply = self.service.install(design, {})
        except LabError as exc:
            raise CalibrationError(exc.code, "the rig file was written but the loop did not "
                                   f"take the new design: {exc.message}") from None
        changes = {k: [getattr(old.params, k), v] for k, v in proposed.items()}
        self.saved = {"by": who, "at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                      "file": self.rig_file.rsplit("/", 1)[-1], "backup": backup.name, "changes": changes}
        self.event({"event": "calibrated", **self.saved, "seq": int(reply.get("applied_seq", 0))})
        log.info("calibration saved by %s: %s (backup %s)", who, changes, backup.name)
        return {"review": {"old": review_of(old), "new": review_of(design), "entries": list(proposed)}}


def _with(params: HeliParams, entries: dict[str, float]) -> HeliParams:
    from dataclasses import replace

    return replace(params, **entries)
