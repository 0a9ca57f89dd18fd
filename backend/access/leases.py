"""One operator per rig: the lease, its queue and how it ends, as a pure state machine (time passed in).

==============  =============================================================================
state           meaning
==============  =============================================================================
free            nobody holds the rig; the next in the queue gets it at once
leased          ``operator`` flies under lease ``epoch`` until ``expires``
landing         the lease ended (``ended_why``): the rig is being landed; nobody may command it
==============  =============================================================================

A lease ends at expiry, on release, when a TA ends it, after :attr:`LeasePolicy.idle_s` without
operator input, :attr:`LeasePolicy.grace_s` after the operator's last browser went away,
:attr:`LeasePolicy.claim_s` after a grant to a user with no console open (not claimed), or when
a booked group's slot starts. Ending a lease never hands the rig over in the air: the book asks
for a landing (``("land", epoch)``) and waits until the rig reports itself down and disarmed
(:meth:`LeaseBook.landed`), and only then grants the next user. Each grant gets a new ``epoch``;
the rig accepts commands carrying the current epoch only, so a stale console cannot fly.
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

    def __post_init__(self) -> None:
        for name in ("slot_s", "warn_s", "idle_s", "grace_s", "claim_s", "landing_timeout_s"):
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

    Actions: ``("grant", user, epoch)``, ``("land", epoch)``, ``("kill", why)``, ``("warn", user, s_left)``.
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
    queue: list[tuple[str, str]] = field(default_factory=list)     # (user, group) in order
    present: dict[str, float] = field(default_factory=dict)        # user -> last report of an open browser
    bookings: list[Booking] = field(default_factory=list)

    # --- users ------------------------------------------------------------------------------
    def join(self, user: str, group: str, now: float) -> list[tuple]:
        """Queue ``user``; a free rig is granted at once."""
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
        """Put ``user`` first in the queue and end the current lease (a TA's 'hand to')."""
        self.queue = [(user, group)] + [(u, g) for u, g in self.queue if u != user]
        return self._end("handed over", now) if self.state == "leased" else self._grant_next(now)

    # --- the rig ----------------------------------------------------------------------------
    def landed(self, now: float) -> list[tuple]:
        """The rig reports itself on the table, disarmed, 0 V: the next user may have it."""
        if self.state != "landing":
            return []
        self.state, self.operator, self.group = "free", "", ""
        return self._grant_next(now)

    def tick(self, now: float) -> list[tuple]:
        """Expiry, idle, grace, booking slots and landing timeouts."""
        p = self.policy
        if self.state == "landing" and now - self.landing_since > p.landing_timeout_s:
            self.landing_since = now
            return [("kill", "the landing was not confirmed in time")]
        if self.state == "free":
            return self._grant_next(now)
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
               "booked_group": booked.group if booked else ""}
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

    def _grant_next(self, now: float) -> list[tuple]:
        if self.state != "free" or not self.queue:
            return []
        booked = self._booking(now)
        order = self._ordered(now)
        if booked is not None and order[0][1] != booked.group:
            return []                    # the slot is the group's: others wait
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
