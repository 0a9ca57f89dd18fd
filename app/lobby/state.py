"""What the lobby knows of every rig of the lab, from the bus, and how a card shows it.

One :class:`LabWatch` per lobby process subscribes, for each rig, to its liveliness token
(``helilab/<rig>/alive``), its camera's (``camera/alive``), telemetry, health, the lease
(``access/lease``) and the lab's audit trail (``access/event``). Zenoh callbacks only check and
store (telemetry is kept as bytes and decoded only when a card is drawn, a few times a second);
the pages read :meth:`LabWatch.snapshot`. The card, the pose sketch and the TA's table are pure
functions of a :class:`RigView`, so they are tested without a bus.
"""

from __future__ import annotations

import html
import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import zenoh

from backend.bus import keys
from backend.bus.messages import MessageError
from backend.bus.telemetry import last_of_batch, unpack_telemetry
from backend.control.faults import fault_names
from plant.io.drops import DropCounter
from plant.signals import Y_E, Y_LAM, Y_P

log = logging.getLogger(__name__)

SILENT_S = 1.5                 # telemetry older than this: the card says "silent"
MAX_JSON = 65536
AUDIT_KEPT = 50
FILTERS = ("all", "free", "mine", "booked")


@dataclass
class RigView:
    """One rig as a card shows it (a snapshot; every field checked on arrival)."""

    rig: str
    console: str = ""                      # the rig's console URL
    alive: bool = False                    # its liveliness token is present
    camera: bool = False                   # its camera's token is present
    camera_seen: bool = False              # its camera was heard since the lobby started: it has one
    fresh: bool = False                    # telemetry heard within SILENT_S
    armed: bool = False
    faults: tuple[str, ...] = ()
    pose: tuple[float, float, float] | None = None     # p, e, lambda [rad]
    lateness_ms: float | None = None       # loop lateness p99 from health [ms]
    lease: dict[str, Any] = field(default_factory=dict)

    @property
    def online(self) -> bool:
        return self.alive and self.fresh

    @property
    def state(self) -> str:
        """offline, silent (token but no telemetry), or the lease's state (free, leased, landing,
        checking, quarantined)."""
        if not self.alive:
            return "offline"
        if not self.fresh:
            return "silent"
        return str(self.lease.get("state") or "free")

    @property
    def operator(self) -> str:
        return str(self.lease.get("operator") or "") if self.lease.get("state") == "leased" else ""

    @property
    def reason(self) -> str:
        """Why the rig is checked or quarantined (the lease authority's words), else ""."""
        if self.lease.get("state") not in ("checking", "quarantined"):
            return ""
        return str(self.lease.get("reason") or "")[:200]

    @property
    def queue(self) -> list[str]:
        return [str(u)[:100] for u in self.lease.get("queue", [])][:100]


def matches(view: RigView, which: str, me: str) -> bool:
    """Whether the card of ``view`` passes the filter ``which`` (one of :data:`FILTERS`) for user ``me``."""
    if which == "free":
        return view.state == "free" and not view.queue and not view.lease.get("booked_group")
    if which == "mine":
        return bool(me) and (view.operator == me or me in view.queue)
    if which == "booked":
        return bool(view.lease.get("booked_group") or view.lease.get("next_booking"))
    return True


def pose_svg(pose: tuple[float, float, float] | None, size: int = 64) -> str:
    """A small sketch of the rig: travel from above (left), elevation and pitch from the side (right).

    ``pose`` is (p, e, lambda) in rad; None draws the empty frames.
    """
    s, r = size, size * 0.4
    c = s / 2
    parts = [f'<svg class="helilab-pose" width="{2 * s}" height="{s}" viewBox="0 0 {2 * s} {s}" '
             'xmlns="http://www.w3.org/2000/svg" style="background:#f4f4f4;border-radius:4px">',
             f'<circle cx="{c}" cy="{c}" r="{r:.1f}" fill="none" stroke="#bbb"/>',
             f'<line x1="{s + 4}" y1="{c}" x2="{2 * s - 4}" y2="{c}" stroke="#bbb"/>']
    if pose is not None and all(math.isfinite(v) for v in pose):
        p, e, lam = pose
        x, y = c + r * math.sin(lam), c - r * math.cos(lam)
        parts.append(f'<line x1="{c}" y1="{c}" x2="{x:.1f}" y2="{y:.1f}" stroke="#1c7ed6" stroke-width="3"/>')
        hx, hy = s + 8 + (s - 16) * math.cos(e), c - (s - 16) * math.sin(e)      # the arm, pivot at the left
        parts.append(f'<line x1="{s + 8}" y1="{c}" x2="{hx:.1f}" y2="{hy:.1f}" stroke="#555" stroke-width="2"/>')
        dx, dy = 10 * math.cos(p), 10 * math.sin(p)                               # the rotor bar, rolled by p
        parts.append(f'<line x1="{hx - dx:.1f}" y1="{hy - dy:.1f}" x2="{hx + dx:.1f}" y2="{hy + dy:.1f}" '
                     'stroke="#e8590c" stroke-width="3"/>')
    parts.append("</svg>")
    return "".join(parts)


def _clock(seconds: Any) -> str:
    ok = isinstance(seconds, (int, float)) and not isinstance(seconds, bool) and math.isfinite(seconds)
    s = max(0, int(seconds)) if ok else 0
    return f"{s // 60}:{s % 60:02d}"


def _when(t: Any) -> str:
    try:
        return time.strftime("%a %H:%M", time.localtime(float(t)))
    except (TypeError, ValueError, OverflowError, OSError):
        return "?"


COLOURS = {"offline": "#868e96", "silent": "#f08c00", "free": "#2f9e44", "leased": "#1c7ed6", "landing": "#f08c00",
           "checking": "#f08c00", "quarantined": "#c92a2a"}
LEASE_STATES = ("free", "leased", "landing", "checking", "quarantined")


def card_html(view: RigView, me: str) -> str:
    """The card of one rig (HTML, every name escaped): state badge, operator, queue, booking,
    camera, faults, the pose sketch and the link to its console."""
    esc = html.escape
    state = view.state
    head = (f'<span class="helilab-rig-state" data-state="{state}" style="color:#fff;background:'
            f'{COLOURS.get(state, "#555")};padding:1px 6px;border-radius:3px">{state.upper()}</span>')
    if state not in ("offline", "silent"):
        head += " · armed" if view.armed else " · disarmed"
    lines = []
    if view.operator:
        who = "you" if view.operator == me else esc(view.operator)
        lines.append(f"operator: {who} · {_clock(view.lease.get('time_left_s'))} left")
    q = view.queue
    place = f" (you: {q.index(me) + 1})" if me in q else ""
    lines.append(f'queue: <span class="helilab-queue-len">{len(q)}</span>{place}')
    if view.reason:
        lines.append(f'<span class="helilab-lease-reason">{esc(view.state)}: {esc(view.reason)}</span>')
    if view.lease.get("booked_group"):
        lines.append(f"booked now by group {esc(str(view.lease['booked_group'])[:40])}")
    if view.lease.get("next_booking"):
        lines.append(f"next booking: {_when(view.lease['next_booking'])}")
    if view.faults:
        lines.append(f'<b style="color:#c92a2a">faults: {esc(", ".join(view.faults))}</b>')
    if view.alive and view.camera_seen and not view.camera:     # a rig without a camera is not down
        lines.append('<span class="helilab-camera-down">camera down</span>')
    link = (f'<a class="helilab-console-link" href="{esc(view.console, quote=True)}" target="_blank" '
            f'rel="noopener">Open console</a>' if view.console.startswith(("http://", "https://")) else "")
    return (f'<div class="helilab-card" data-rig="{esc(view.rig, quote=True)}" style="font:12px sans-serif">'
            f'<div>{head}</div><div style="display:flex;gap:8px;align-items:center">{pose_svg(view.pose)}'
            f'<div>{"<br>".join(lines)}</div></div><div>{link}</div></div>')


def overview_html(views: list[RigView]) -> str:
    """The TA's table of every rig: status, operator, time left, loop lateness, faults, queue."""
    esc = html.escape
    rows = []
    for v in views:
        late = f"{v.lateness_ms:.3f} ms" if v.lateness_ms is not None else "–"
        left = _clock(v.lease.get("time_left_s")) if v.operator else "–"
        rows.append(f'<tr data-rig="{esc(v.rig, quote=True)}">' + "".join(
            f"<td>{c}</td>" for c in (esc(v.rig), v.state + (" · armed" if v.armed and v.online else "")
                                      + (f" ({esc(v.reason)})" if v.reason else ""),
                                      esc(v.operator) or "–", left, late, esc(", ".join(v.faults)) or "–",
                                      len(v.queue))) + "</tr>")
    return ('<table class="helilab-overview" style="font:11px sans-serif;border-collapse:collapse;width:100%">'
            "<tr><th>rig</th><th>status</th><th>operator</th><th>left</th><th>lateness p99</th><th>faults</th>"
            "<th>queue</th></tr>" + "".join(rows) + "</table>")


def _bounded_json(sample: zenoh.Sample) -> dict[str, Any]:
    raw = sample.payload.to_bytes()
    if len(raw) > MAX_JSON:
        raise ValueError(f"{len(raw)} bytes, more than {MAX_JSON}")
    obj = json.loads(raw)
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    return obj


class LabWatch:
    """Every rig's state from the bus (see the module text); ``consoles`` maps rig -> console URL."""

    def __init__(self, session: zenoh.Session, consoles: dict[str, str]) -> None:
        self.session, self.consoles = session, dict(consoles)
        self.drops = DropCounter(log)
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._camera: set[str] = set()
        self._camera_seen: set[str] = set()
        self._tm: dict[str, tuple[float, bytes]] = {}
        self._health: dict[str, float] = {}
        self._lease: dict[str, dict[str, Any]] = {}
        self.audit: deque[dict[str, Any]] = deque(maxlen=AUDIT_KEPT)
        self.audit_seq = 0
        self._decl: list[Any] = []
        names = {keys.RigKeys(r).alive: r for r in consoles}
        cams = {keys.RigKeys(r).camera_alive: r for r in consoles}
        for rig in consoles:
            k = keys.RigKeys(rig)
            self._decl += [
                session.declare_subscriber(k.telemetry_batch, lambda s, rig=rig: self._on_tm(rig, s)),
                session.declare_subscriber(k.health, lambda s, rig=rig: self._on_json(rig, s, self._on_health)),
                session.declare_subscriber(k.access_lease, lambda s, rig=rig: self._on_json(rig, s, self._on_lease)),
                session.declare_subscriber(k.access_event, lambda s, rig=rig: self._on_json(rig, s, self._on_event)),
            ]
        for table, into, seen in ((names, self._alive, set()), (cams, self._camera, self._camera_seen)):
            for key in table:
                self._decl.append(session.liveliness().declare_subscriber(
                    key, lambda s, t=table, i=into, n=seen: self._on_token(t, i, n, s), history=True))

    def _on_token(self, table: dict[str, str], into: set[str], seen: set[str], sample: zenoh.Sample) -> None:
        rig = table.get(str(sample.key_expr))
        if rig is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                into.add(rig)
                seen.add(rig)
            else:
                into.discard(rig)

    def _on_tm(self, rig: str, sample: zenoh.Sample) -> None:
        self._tm[rig] = (time.monotonic(), last_of_batch(sample.payload.to_bytes()))   # decoded when drawn

    def _on_json(self, rig: str, sample: zenoh.Sample, handler: Any) -> None:
        try:
            handler(rig, _bounded_json(sample))
        except (ValueError, TypeError, KeyError) as exc:
            self.drops.drop(str(sample.key_expr), exc)

    def _on_health(self, rig: str, obj: dict[str, Any]) -> None:
        v = obj.get("lateness_p99_ms")
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            self._health[rig] = float(v)

    def _on_lease(self, rig: str, obj: dict[str, Any]) -> None:
        if not isinstance(obj.get("queue", []), list) or not isinstance(obj.get("operator", ""), str):
            raise ValueError("queue or operator of the wrong type")
        if obj.get("state") not in LEASE_STATES:
            raise ValueError(f"unknown lease state {str(obj.get('state'))[:20]!r}")
        self._lease[rig] = obj

    def _on_event(self, rig: str, obj: dict[str, Any]) -> None:
        entry = {"t": obj.get("time"), "user": str(obj.get("user", ""))[:80], "rig": rig,
                 "action": str(obj.get("action", ""))[:40],
                 "detail": obj.get("detail") if isinstance(obj.get("detail"), dict) else {}}
        with self._lock:
            self.audit.appendleft(entry)
            self.audit_seq += 1

    def view(self, rig: str, now: float | None = None) -> RigView:
        """The rig's card state now (telemetry decoded here, once per call)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            alive, camera, seen = rig in self._alive, rig in self._camera, rig in self._camera_seen
        v = RigView(rig, self.consoles.get(rig, ""), alive, camera, seen, lease=dict(self._lease.get(rig, {})),
                    lateness_ms=self._health.get(rig))
        heard = self._tm.get(rig)
        if heard is not None:
            v.fresh = now - heard[0] < SILENT_S
            try:
                tm = unpack_telemetry(heard[1])
                v.armed, v.faults = bool(tm.armed), tuple(fault_names(int(tm.flags)))
                v.pose = (float(tm.y[Y_P]), float(tm.y[Y_E]), float(tm.y[Y_LAM]))
            except MessageError as exc:
                self.drops.drop(keys.RigKeys(rig).telemetry_batch, exc)
        return v

    def snapshot(self) -> list[RigView]:
        now = time.monotonic()
        return [self.view(r, now) for r in self.consoles]

    def audit_entries(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self.audit)

    def close(self) -> None:
        for d in self._decl:
            d.undeclare()
