"""Who may do what in one browser: the signed-in account, its role on the rig from the lease, and
the per-browser link that enforces it.

=============  ==========================================================================
role           what the page offers (and what :class:`ClientLink` lets through)
=============  ==========================================================================
open           a lab without sign-in (``helilab ui`` alone, replays): everything, no epoch
spectator      a signed-in user not holding the lease: the rig, plots, status, the lease,
               Join / Leave queue; no command reaches the bus
operator       holds the lease: Arm, KILL, stick, Take off / Land, tuning Apply, Record,
               Release; every command carries the lease's epoch and its key
ta             a teaching assistant or admin: KILL at any time and the TA panel; an operator
               too while holding the lease
=============  ==========================================================================

On a replay rig every motor control is absent, and Play, Pause, seek and speed are every
browser's that got the console (an open one's, or a signed-in watcher's: :mod:`app.watchers`).
The checks are made here, server side, when a command is sent, so a forged GUI message from a
spectator's page changes nothing on the bus, whatever the page shows.

The lease's key (the credential the rig checks beside the public epoch) is asked of the lease
authority (``do: lease_key``) with the operator's own session token, once per epoch, when the
public lease names this browser's user as operator; it stays in this process, is attached to
that user's writes only, and never reaches a page.
"""

from __future__ import annotations

import html
import math
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from backend.bus.replies import LabError, error_reply

log = logging.getLogger(__name__)

INPUT_EVERY_S = 1.0          # operator input reported to the lease authority at most this often
KEY_RETRY_S = 1.0            # a lease key the authority did not give is asked again at most this often
MAX_KEY_CHARS = 64
WARN_S = 120.0               # the operator is warned this long before the lease ends
STAFF = ("ta", "admin")


@dataclass(frozen=True)
class Account:
    """A signed-in user: ``name``, account ``role`` (student, ta, admin), ``group`` and session ``token``."""

    name: str
    role: str
    group: str
    token: str

    @classmethod
    def of(cls, user: dict[str, Any], token: str) -> "Account":
        """From the lease authority's ``user`` reply (``name``, ``role``, ``grp``)."""
        return cls(str(user.get("name", ""))[:100], str(user.get("role", "student"))[:20],
                   str(user.get("grp", ""))[:100], token)

    @property
    def staff(self) -> bool:
        return self.role in STAFF


@dataclass(frozen=True)
class Role:
    """This browser's role on the rig now (see the module table)."""

    name: str                # open, spectator, operator
    ta: bool = False

    @property
    def flies(self) -> bool:
        """Motor controls: Arm, stick, manoeuvres, Apply, Record."""
        return self.name in ("open", "operator")

    @property
    def kills(self) -> bool:
        return self.flies or self.ta


def role_of(account: Account | None, lease: dict[str, Any]) -> Role:
    """The role of ``account`` under the ``lease`` message (None: an open lab)."""
    if account is None:
        return Role("open")
    holds = lease.get("state") == "leased" and lease.get("operator") == account.name
    return Role("operator" if holds else "spectator", ta=account.staff)


def _clock(seconds: Any) -> str:
    ok = isinstance(seconds, (int, float)) and not isinstance(seconds, bool) and math.isfinite(seconds)
    s = min(max(0, int(seconds)), 99 * 3600) if ok else 0
    return f"{s // 60}:{s % 60:02d}"


def lease_text(lease: dict[str, Any], account: Account | None) -> str:
    """The lease in words (HTML, names escaped): who flies, time left, the queue and this user's place."""
    if not lease:
        return "no lease authority heard yet"
    state, op = lease.get("state"), str(lease.get("operator", ""))[:100]
    queue = [str(u)[:100] for u in lease.get("queue", [])][:50]
    me = account.name if account else ""
    esc = html.escape
    if state == "leased":
        who = "you" if op == me else f"<b>{esc(op)}</b>"
        head = f"flown by {who} · {_clock(lease.get('time_left_s'))} left"
    elif state == "landing":
        head = f"landing (lease ended: {esc(str(lease.get('ended_why', ''))[:80])}); the next user gets the rig once it is down"
    elif state == "checking":
        head = f"being checked before the next user ({esc(str(lease.get('reason', ''))[:120])})"
    elif state == "quarantined":
        head = (f"out of service: {esc(str(lease.get('reason', ''))[:120])}; "
                "a teaching assistant must clear it before anyone flies")
    else:
        head = "free: join the queue to fly"
    if lease.get("booked_group"):
        head += f" · booked by group {esc(str(lease['booked_group'])[:40])}"
    place = queue.index(me) + 1 if me in queue and not (state == "leased" and op == me) else 0   # flying: no place
    line = f"queue: {esc(', '.join(queue))}" if queue else "queue: empty"
    if place:
        line += f" · you are number {place}"
    return f"{head}<br>{line}"


def warning(lease: dict[str, Any], account: Account | None) -> bool:
    """True while ``account`` holds the lease with at most :data:`WARN_S` left."""
    t = lease.get("time_left_s")
    return (account is not None and lease.get("state") == "leased" and lease.get("operator") == account.name
            and isinstance(t, (int, float)) and t <= WARN_S)


class ClientLink:
    """One browser's view of the :class:`~app.link.RigLink`: commands pass only for the role that
    may send them, carry the lease's epoch, and count as operator input. Everything else (the
    buffer, status, previews) is the rig link's own."""

    def __init__(self, link: Any, account: Account | None, pool: Any = None,
                 on_expired: Callable[[], None] | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self._link, self.account, self._pool, self._clock = link, account, pool, clock
        self.on_expired = on_expired
        self._last_input = -float("inf")
        self._lock = threading.Lock()
        self.refused = 0                       # commands this browser's role did not allow
        self._key: tuple[int, str | None, float] | None = None   # (epoch, its key or None, when asked)
        self._fetching = False

    def ask(self, do: str, **extra: Any) -> dict[str, Any]:
        """A request to the lease authority with this user's token; an unknown token signs the page out."""
        if self.account is None:
            return error_reply(LabError("no sign-in on an open console", code="token"))
        reply = self._link.request(self.account.token, do, **extra)
        if not reply.get("ok"):
            err = reply.get("error") or {}
            if err.get("code") == "token" and self.on_expired is not None:
                self.on_expired()
            log.info("%s: %s refused: %s", self.account.name, do, str(err.get("message", ""))[:200])
        return reply

    def report(self, do: str, extra: dict[str, Any]) -> None:
        """``ask`` on the pool: fire and forget."""
        if self._pool is None:
            return
        try:
            self._pool.submit(self.ask, do, **extra)
        except RuntimeError:         # the console is shutting down: the lease authority sees it go
            log.debug("%s not reported: the console is closing", do)

    # what the rig link does on the bus is passed on only through this class's own methods
    _NOT_PASSED = frozenset({"joystick", "arm", "kill", "manoeuvre", "record", "set_config", "calibration",
                             "replay_cmd", "signin", "request", "close"})

    def __getattr__(self, name: str) -> Any:   # what is not a command is the rig link's (buffer, status, previews)
        if name in ClientLink._NOT_PASSED or name.startswith("_"):
            raise AttributeError(f"{name} is not passed on to a browser's link")
        return getattr(self._link, name)

    @property
    def rig_link(self) -> Any:
        """The shared rig link, for what every browser of the rig shares (the camera's watch)."""
        return self._link

    @property
    def role(self) -> Role:
        lease = self._link.lease
        role = role_of(self.account, lease)
        if role.name == "operator" and self._pool is not None and self._cached_key(lease.get("epoch")) is None:
            self._prefetch(lease.get("epoch"))          # ready before the operator's first command
        return role

    def _may(self, what: str, kills: bool = False) -> tuple[bool, Role, int | None, str | None]:
        """One read of the lease: may this browser send ``what`` under it, as which role, with that
        same lease's epoch (a lease that moves between two reads could lend an old operator the
        epoch of the landing) and, for its operator, that epoch's key."""
        lease = self._link.lease
        role = role_of(self.account, lease)
        epoch = None if self.account is None or not lease else lease.get("epoch")
        ok = self._allowed(what, role.kills if kills else role.flies, role)
        key = self.lease_key(epoch) if ok and role.name == "operator" else None
        return ok, role, epoch, key

    # --- the lease's key ------------------------------------------------------------------
    def _cached_key(self, epoch: Any) -> str | None:
        cached = self._key
        return cached[1] if cached is not None and cached[0] == epoch else None

    def _prefetch(self, epoch: Any) -> None:
        with self._lock:
            if self._fetching:
                return
            self._fetching = True
        try:
            self._pool.submit(self._fetch_key, epoch)
        except RuntimeError:         # the console is shutting down
            with self._lock:
                self._fetching = False

    def _fetch_key(self, epoch: Any) -> None:
        try:
            self.lease_key(epoch)
        finally:
            with self._lock:
                self._fetching = False

    def lease_key(self, epoch: Any) -> str | None:
        """The key of lease ``epoch``, asked of the lease authority with this user's token once per
        epoch (a refusal again at most every :data:`KEY_RETRY_S`); None when it gives none (this user
        is not the operator, the lease moved on). Only the operator's writes ever call it."""
        if self.account is None or isinstance(epoch, bool) or not isinstance(epoch, int):
            return None
        now = self._clock()
        cached = self._key
        if cached is not None and cached[0] == epoch and (cached[1] is not None or now - cached[2] < KEY_RETRY_S):
            return cached[1]
        reply = self.ask("lease_key")
        key = reply.get("lease_key") if reply.get("ok") and reply.get("epoch") == epoch else None
        if not isinstance(key, str) or not key.isascii() or not 0 < len(key) <= MAX_KEY_CHARS:
            key = None
        self._key = (epoch, key, now)          # one assignment: the last epoch's key is forgotten
        return key

    def _allowed(self, what: str, ok: bool, role: Role | None = None) -> bool:
        if not ok:
            self.refused += 1
            log.info("refused %s from %s (%s)", what, self.account.name if self.account else "?",
                     (role or self.role).name)
        return ok

    def input(self) -> None:
        """The operator did something: tell the lease authority (at most once a second)."""
        if self.account is None:
            return
        with self._lock:
            now = self._clock()
            if now - self._last_input < INPUT_EVERY_S:
                return
            self._last_input = now
        self.report("input", {})

    def arm(self, who: str = "this console") -> None:
        ok, _, epoch, key = self._may("arm")
        if ok:
            self._link.arm(who, epoch=epoch, lease=key)
            self.input()

    def kill(self, who: str = "this console") -> None:
        """KILL: the operator's, or a TA's at any time (a TA's kill also goes through the lease
        authority); a kill needs no lease, so it carries no key."""
        lease = self._link.lease
        role = role_of(self.account, lease)
        ok = self._allowed("kill", role.kills, role)
        epoch = None if self.account is None or not lease else lease.get("epoch")
        if not ok:
            return
        self._link.kill(who, epoch=epoch)
        if role.ta and not role.flies:
            self.report("kill", {})           # written to the audit trail by the lease authority
        elif role.flies:
            self.input()

    def manoeuvre(self, name: str) -> None:
        ok, _, epoch, key = self._may("manoeuvre")
        if ok:
            self._link.manoeuvre(name, epoch=epoch, lease=key)
            self.input()

    def record(self, start: bool) -> None:
        ok, _, epoch, key = self._may("record")
        if ok:
            self._link.record(start, epoch=epoch, lease=key)
            self.input()

    def joystick(self, x: float, y: float, held: bool) -> None:
        lease = self._link.lease
        role = role_of(self.account, lease)
        if role.flies:
            epoch = None if self.account is None or not lease else lease.get("epoch")
            key = self.lease_key(epoch) if role.name == "operator" else None
            self._link.joystick(x, y, held, epoch=epoch, lease=key)
            if held:
                self.input()

    def replay_cmd(self, **cmd: Any) -> None:
        """Play, pause, seek a replay: on an open console, or on a replay rig's, whose signed-in
        browsers are its watchers (its console admits only them: :mod:`app.watchers`)."""
        if self._allowed("replay", self.account is None or self._link.is_replay):
            self._link.replay_cmd(**cmd)

    def set_config(self, patch: dict[str, Any]) -> dict[str, Any]:
        ok, _, epoch, key = self._may("configuration")
        if not ok:
            return error_reply(LabError("only the operator holding the lease may apply a design", code="role"))
        self.input()
        return self._link.set_config(patch, epoch=epoch, lease=key)

    def calibration(self, body: dict[str, Any]) -> dict[str, Any]:
        """A calibration request: reading the wizard's state is anyone's (it carries no key); every
        step that acts (zero, measure, save, ...) is the operator's, under the lease's epoch and key."""
        if body.get("do", "state") == "state":
            lease = self._link.lease
            return self._link.calibration(body, epoch=None if self.account is None or not lease else lease.get("epoch"))
        ok, _, epoch, key = self._may("calibration")
        if not ok:
            return error_reply(LabError("only the operator holding the lease may calibrate", code="role"))
        self.input()
        return self._link.calibration(body, epoch=epoch, lease=key)
