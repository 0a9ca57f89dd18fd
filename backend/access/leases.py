"""One operator per rig: the lease, its queue and how it ends, as a pure state machine (time passed in).

==============  =============================================================================
state           meaning
==============  =============================================================================
free            nobody holds the rig; the next in the queue gets it at once
leased          ``operator`` flies under lease ``epoch`` until ``expires``
landing         the lease ended (``ended_why``), or a grant found the free rig armed: the rig is
                being landed; nobody may command it
checking        the rig is down and disarmed: it must pass the check (at rest on the table, the
                loop healthy, no blocking fault latched) before anyone gets it
quarantined     the check did not pass within :attr:`LeasePolicy.check_s` (``reason``): nobody
                gets the rig until a TA clears it (:meth:`LeaseBook.clear`)
==============  =============================================================================

A lease ends at expiry, on release, when a TA ends it, after :attr:`LeasePolicy.idle_s` without
operator input, :attr:`LeasePolicy.grace_s` after the operator's last browser went away,
:attr:`LeasePolicy.claim_s` after a grant to a user with no console open (not claimed), or when
a booked group's slot starts. Ending a lease never hands the rig over in the air: the book asks
for a landing (``("land", epoch)``) and waits until the rig reports itself down and disarmed
(:meth:`LeaseBook.landed`), checks it, and only then grants the next user. Each grant gets a new
``epoch``; the rig accepts commands carrying the current epoch only, so a stale console cannot fly.

The hand-over fails closed: the book keeps the rig's condition as last observed
(:meth:`LeaseBook.observe`: armed, and what stops a grant, "" when nothing does), and no grant is
made while the rig is armed (a free rig found armed is landed first) or while that condition names
a problem (the rig is checked until it passes, or is quarantined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

PRESENT_S = 15.0     # a report of an open browser counts this long (consoles repeat it every 5 s)


class PolicyError(ValueError):
    """A lease setting out of range (a command line's or a lab file's): said without a traceback."""

    user_facing = True


@dataclass(frozen=True)
class LeasePolicy:
    slot_s: float = 20 * 60.0        # a lease's length
    warn_s: float = 2 * 60.0         # warn this long before the end
    idle_s: float = 3 * 60.0         # no operator input this long ends the lease
    grace_s: float = 10.0            # the operator's last browser gone this long ends it
    # a user granted the rig with no console open has this long (never less than grace_s) to open one
    claim_s: float = 60.0
    landing_timeout_s: float = 60.0  # a landing not confirmed by then: the rig is killed
    check_s: float = 30.0            # a landed rig that does not pass its check by then is quarantined

    def __post_init__(self) -> None:
        for name in ("slot_s", "warn_s", "idle_s", "grace_s", "claim_s", "landing_timeout_s", "check_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0 < v <= 86400):
                raise PolicyError(f"lease policy {name} must be within 0..86400 s, got {v!r}")

    @property
    def claim_after_s(self) -> float:
        """How long a user granted the rig with no console open has to open one."""
        return max(self.claim_s, self.grace_s)


@dataclass(frozen=True)
class Booking:
    """A group's slot, ``t_from`` to ``t_to`` on the book's clock (the one its methods' ``now`` is on)."""

    group: str
    t_from: float
    t_to: float


@dataclass
class LeaseBook:
    """The lease of one rig. Every method takes ``now`` [s]; methods return actions for the rig.

    Actions: ``("grant", user, epoch)``, ``("land", epoch, why)``, ``("kill", why)``,
    ``("warn", user, s_left)``, ``("check", problem)`` (the check started, or found something new),
    ``("checked", )`` (passed), ``("quarantine", reason)``, ``("cleared", reason)``.
    """

    rig: str
    policy: LeasePolicy = field(default_factory=LeasePolicy)
    state: str = "free"
    operator: str = ""
    group: str = ""
    epoch: int = 0
    since: float = 0.0
    expires: float = 0.0
    last_input: float = 0.0
    away_since: float | None = None
    away_for_s: float = 0.0          # how long the operator may stay away from away_since ...
    away_why: str = ""               # ... and why the lease ends after that
    warned: bool = False
    ended_why: str = ""
    landing_since: float = 0.0
    check_since: float = 0.0
    reason: str = ""                 # what the check found (checking), or why the rig is quarantined
    armed: bool = False              # the rig's condition, as last observed (observe) ...
    problem: str = ""                # ... and what stops a grant ("" when nothing does)
    queue: list[tuple[str, str]] = field(default_factory=list)     # (user, group) in order
    present: dict[str, float] = field(default_factory=dict)        # user -> last report of an open browser
    bookings: list[Booking] = field(default_factory=list)

    # --- users ------------------------------------------------------------------------------
    def join(self, user: str, group: str, now: float) -> list[tuple]:
        """Queue ``user``; a free rig is granted at once if it is fit (disarmed, no problem observed),
        else it is landed or checked first."""
        if user != self.operator and all(u != user for u, _ in self.queue):
            self.queue.append((user, group))
        return self._grant_next(now)

    def leave(self, user: str, now: float) -> list[tuple]:
        """Leave the queue, or release the rig when ``user`` is the operator."""
        self.queue = [(u, g) for u, g in self.queue if u != user]
        if user == self.operator and self.state == "leased":
            return self._end("released", now)
        return []

    def place(self, user: str, now: float) -> int:
        """1-based place in the queue in the order it is served (0: not queued)."""
        for i, (u, _) in enumerate(self._ordered(now)):
            if u == user:
                return i + 1
        return 0

    def input(self, user: str, now: float) -> None:
        """The operator did something (stick, command, tuning): not idle."""
        if user == self.operator:
            self.last_input = now

    def browsers(self, user: str, count: int, now: float) -> None:
        """How many browsers ``user`` has open, as consoles report (again every few seconds for the
        operator and the queue): the grace period starts when the operator's drops to 0, and a
        grant to a user not reported present within :data:`PRESENT_S` starts the claim period."""
        if count > 0:
            self.present[user] = now
        else:
            self.present.pop(user, None)
        if user != self.operator:
            return
        if count > 0:
            self.away_since = None
        elif self.away_since is None:
            self.away_since, self.away_for_s, self.away_why = now, self.policy.grace_s, "operator left"

    # --- teaching assistants ----------------------------------------------------------------
    def end(self, why: str, now: float) -> list[tuple]:
        """End the lease (a TA, or the lab shutting down)."""
        return self._end(why, now) if self.state == "leased" else []

    def extend(self, seconds: float, now: float) -> None:
        if self.state == "leased" and 0 < seconds <= 4 * 3600:
            self.expires += seconds
            self.warned = self.expires - now <= self.policy.warn_s and self.warned

    def hand_to(self, user: str, group: str, now: float) -> list[tuple]:
        """Put ``user`` first in the queue (queuing them if they were not) and end the current lease
        (a TA's 'hand to'); on a free rig, the grant follows the same check as any other (an armed
        rig lands first). The operator already holding the rig is no hand-over: nothing changes."""
        if user == self.operator and self.state == "leased":
            return []
        self.queue = [(user, group)] + [(u, g) for u, g in self.queue if u != user]
        return self._end("handed over", now) if self.state == "leased" else self._grant_next(now)

    def clear(self, now: float) -> list[tuple]:
        """A TA clears a quarantined rig (the service refuses one still armed): it is offered again,
        its reason said once more in the ``cleared`` action; the next grant is made at once."""
        if self.state != "quarantined":
            return []
        why, self.state, self.reason = self.reason, "free", ""
        return [("cleared", why)] + self._grant_next(now, checked=True)

    # --- the rig ----------------------------------------------------------------------------
    def observe(self, armed: bool, problem: str, now: float) -> list[tuple]:
        """The rig's condition now: ``armed``, and ``problem``, what stops a grant ("" when it is
        at rest on the table with a healthy loop). A checking rig that passes goes free (and to
        the next user); a landing rig that is disarmed is checked."""
        self.armed, self.problem = bool(armed), str(problem)[:200]
        if self.state == "landing" and not self.armed:
            return self.landed(now)
        if self.state == "checking":
            return self._check(now)
        return []

    def landed(self, now: float) -> list[tuple]:
        """The rig reports itself on the table, disarmed, 0 V: it is checked, then the next user
        may have it (at once when the condition last observed names no problem)."""
        if self.state != "landing":
            return []
        self.armed = False
        self.state, self.operator, self.group = "checking", "", ""
        self.check_since, self.reason = now, ""
        return self._check(now)

    def tick(self, now: float) -> list[tuple]:
        """Expiry, idle, grace, booking slots and landing timeouts."""
        p = self.policy
        if self.state == "landing" and now - self.landing_since > p.landing_timeout_s:
            self.landing_since = now
            return [("kill", "the landing was not confirmed in time")]
        if self.state == "free":
            return self._grant_next(now)
        if self.state == "checking":
            acts = self._check(now)
            if self.state == "checking" and now - self.check_since >= p.check_s:
                self.state, self.reason = "quarantined", self.reason or "the check did not pass"
                return acts + [("quarantine", self.reason)]
            return acts
        if self.state != "leased":
            return []
        booked = self._booking(now)
        if now >= self.expires:
            return self._end("expired", now)
        if now - self.last_input >= p.idle_s:
            return self._end("idle", now)
        if self.away_since is not None and now - self.away_since >= self.away_for_s:
            return self._end(self.away_why, now)
        if booked is not None and self.group != booked.group:
            return self._end(f"booked by group {booked.group}", now)
        if not self.warned and self.expires - now <= p.warn_s:
            self.warned = True
            return [("warn", self.operator, self.expires - now)]
        return []

    def view(self, now: float) -> dict[str, Any]:
        """What consoles show: state, operator, epoch, time left, the queue in serving order."""
        booked = self._booking(now)
        out = {"rig": self.rig, "state": self.state, "operator": self.operator, "group": self.group,
               "epoch": self.epoch, "time_left_s": max(0.0, self.expires - now) if self.state == "leased" else 0.0,
               "queue": [u for u, _ in self._ordered(now)], "ended_why": self.ended_why,
               "booked_group": booked.group if booked else "",
               "reason": self.reason if self.state in ("checking", "quarantined") else ""}
        upcoming = [b.t_from for b in self.bookings if b.t_from > now]
        if upcoming:
            out["next_booking"] = min(upcoming)      # epoch s of the next booked slot
        return out

    # --- inside -----------------------------------------------------------------------------
    def _booking(self, now: float) -> Booking | None:
        return next((b for b in self.bookings if b.t_from <= now < b.t_to), None)

    def _ordered(self, now: float) -> list[tuple[str, str]]:
        booked = self._booking(now)
        if booked is None:
            return list(self.queue)
        return [q for q in self.queue if q[1] == booked.group] + [q for q in self.queue if q[1] != booked.group]

    def _check(self, now: float) -> list[tuple]:
        """The checking rig's condition: passed (free, the next user), or what it found, said once."""
        if not self.armed and not self.problem:
            self.state, self.reason = "free", ""
            return [("checked",)] + self._grant_next(now)
        found = self.problem or "the rig is armed"
        if found == self.reason:
            return []
        self.reason = found
        return [("check", found)]

    def _grant_next(self, now: float, checked: bool = False) -> list[tuple]:
        """The next user's grant, on a free rig found fit: an armed one is landed first, one with a
        problem is checked (``checked``: a TA cleared it, its problem waived)."""
        if self.state != "free" or not self.queue:
            return []
        booked = self._booking(now)
        order = self._ordered(now)
        if booked is not None and order[0][1] != booked.group:
            return []                    # the slot is the group's: others wait
        if self.armed:                   # armed while free: it lands (and is checked) before any grant
            return self._end("armed while free", now)
        if self.problem and not checked:
            self.state, self.check_since, self.reason = "checking", now, ""
            return self._check(now)
        user, group = order[0]
        self.queue.remove((user, group))
        self.epoch += 1
        self.state, self.operator, self.group = "leased", user, group
        self.since = self.last_input = now
        self.expires = now + self.policy.slot_s
        self.warned, self.ended_why = False, ""
        if now - self.present.get(user, -math.inf) <= PRESENT_S:
            self.away_since = None
        else:                            # granted while away (queued from the lobby, or the page closed)
            self.away_since, self.away_why = now, "not claimed"
            self.away_for_s = self.policy.claim_after_s
        return [("grant", user, self.epoch)]

    def _end(self, why: str, now: float) -> list[tuple]:
        self.state, self.ended_why, self.landing_since = "landing", why, now
        ended = self.epoch
        self.epoch += 1                  # nobody's epoch while the rig lands
        return [("land", ended, why)]


BLOCKING_FAULTS = ("stalled", "plant_fault", "plant_timeout", "non_finite")   # the loop is not healthy
STATUS_STALE_S = 3.0      # a rig's status older than this [s] says nothing of it (the loop sends 10 Hz)


def rig_problem(status: dict[str, Any] | None, age_s: float) -> tuple[str, list[str]]:
    """What stops a grant on a rig whose last ``status`` (the loop's, 10 Hz) is ``age_s`` old:
    ("" when nothing does, else in words), and the latched faults that do not stop it, to be
    named (``killed``, ``deadman``). Fails closed: a status never heard, silent, without
    ``at_rest`` or with a fault list that is no list of names is a problem."""
    if status is None:
        return "the rig's status was never heard", []
    if not age_s <= STATUS_STALE_S:
        return f"the rig's status is silent ({min(age_s, 1e6):.0f} s)", []
    faults = status.get("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        return "the rig's status has no readable fault list", []
    faults = [f[:32] for f in faults[:16]]
    blocking = [f for f in faults if f in BLOCKING_FAULTS]
    if blocking:
        return "fault latched: " + ", ".join(blocking), []
    if status.get("at_rest") is not True:
        return "the rig is not at rest on the table", []
    return "", [f for f in faults if f not in BLOCKING_FAULTS]
