"""The lease authority on the bus: sign-in, the queue and leases of its rigs, the audit trail.

One process (``helilab access``) owns the lab database and a :class:`~backend.access.leases.LeaseBook`
per rig. Consoles never open the database: they ask this service over the bus.

=================================  ==========  ====================================================
key                                kind        payload
=================================  ==========  ====================================================
helilab/<rig>/access/signin        queryable   ``{"name", "password", "client"}``, ``{"invite", "client"}``,
                                               ``{"resume": token}`` or ``{"signout": token}``
helilab/<rig>/access/request       queryable   ``{"token", "do": join|leave|input|browsers|end|extend|
                                               hand_to|kill|audit|
                                               recordings|lease_key, ...}``
helilab/<rig>/access/lease         put, 2 Hz   the lease: state, operator, epoch, time left, queue
helilab/<rig>/access/event         put         every audit entry as it is written: ``{"user", "rig",
                                               "time", "action", "detail"}`` (recordings keep them)
=================================  ==========  ====================================================

Replies are ``{"ok": true, ...}`` or the bus's one error reply (:mod:`backend.bus.replies`, a Zenoh
error reply) ``{"ok": false, "error": {"code", "field", "message"}}`` with the codes ``signin`` (a
wrong name or password: one message for both), ``throttled``, ``token`` (expired, tampered, used),
``role`` (not allowed for this user), ``no_lease``, ``malformed``. ``lease_key`` answers the
operator alone with ``epoch`` and ``lease_key``, the key of the current lease
(:func:`backend.access.rights.lease_key`, from the lab file's ``lease_secret``), which every
lease-needing write to the rig carries. Ending a lease sends the rig ``cmd/manoeuvre`` ``land``
with the landing epoch and its key; the next user gets the rig once its status says it is
disarmed.

Leases count on ``clock`` (:func:`time.monotonic`: a wall clock set back or forward ends no lease);
invites, guest sessions, bookings and the audit trail are in wall time (``wall``). A test passes
clocks of its own and steps :meth:`AccessService.tick` instead of waiting.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any, Callable

import zenoh

from backend.access.db import MAX_DETAIL, LabDB
from backend.access.leases import Booking, LeaseBook, LeasePolicy
from backend.access.rights import lease_key
from backend.access.tokens import read_invite
from backend.bus import keys
from backend.bus.messages import MAX_QUERY_BYTES, encoding, to_json
from backend.bus.replies import LabError, serve

log = logging.getLogger(__name__)
PUBLISH_EVERY_S = 0.5
GUEST_TTL_S = 4 * 3600
TA_ACTIONS = ("end", "extend", "hand_to", "audit")
RECORDINGS_LISTED = 200
LIMITS = {"max_depth": 4, "finite": True}     # what a request may be: no NaN, at most 4 deep


def access_keys(rig: str) -> dict[str, str]:
    k = keys.RigKeys(rig)
    return {"signin": k.key("access/signin"), "request": k.key("access/request"), "lease": k.access_lease,
            "event": k.access_event}


class AccessService:
    """Sign-in and leases for ``rigs``; every method that changes a lease acts on the rig through the bus.

    ``clock`` [s] times the leases (slot, idle, grace, claim, landing); ``wall`` [epoch s] reads
    invites, bookings and the audit's times.
    """

    def __init__(self, session: zenoh.Session, db: LabDB, rigs: list[str], secret: bytes,
                 policy: LeasePolicy = LeasePolicy(), clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time, lease_secret: str = "") -> None:
        self.session, self.db, self.secret, self.clock, self.wall = session, db, secret, clock, wall
        self.lease_secret = lease_secret          # the lab file's: makes each lease's key
        self.books = {r: LeaseBook(r, policy) for r in rigs}
        self.armed: dict[str, bool] = {r: False for r in rigs}       # from each rig's status
        self.manoeuvre: dict[str, str] = {r: "" for r in rigs}
        self.recording: dict[str, str] = {r: "" for r in rigs}      # the file each rig's recorder writes
        self._lock = threading.RLock()
        self._pubs, self._events, self._decl = {}, {}, []
        for rig in rigs:
            ak = access_keys(rig)
            self._pubs[rig] = session.declare_publisher(ak["lease"], encoding=encoding("json", "Lease"))
            self._events[rig] = session.declare_publisher(ak["event"], encoding=encoding("json", "AccessEvent"))
            self._decl += [
                serve(session, ak["signin"], lambda body, rig=rig: self.signin(rig, body), "access", **LIMITS),
                serve(session, ak["request"], lambda body, rig=rig: self.request(rig, body), "access", **LIMITS),
                session.declare_subscriber(keys.RigKeys(rig).status, lambda s, rig=rig: self._on_status(rig, s)),
                session.declare_subscriber(keys.RigKeys(rig).record_status,
                                           lambda s, rig=rig: self._on_record_status(rig, s)),
            ]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="helilab-access", daemon=True)
        self._thread.start()

    # --- the bus ------------------------------------------------------------------------
    def _on_status(self, rig: str, sample: zenoh.Sample) -> None:
        try:
            st = json.loads(sample.payload.to_bytes())
            self.manoeuvre[rig] = str(st.get("manoeuvre") or "")
            self.armed[rig] = bool(st.get("armed")) or bool(self.manoeuvre[rig])
        except (ValueError, AttributeError):
            pass

    def _audit(self, user: str, rig: str, action: str, detail: dict[str, Any] | None = None) -> None:
        """Write an audit entry, and publish it on the rig's ``access/event``."""
        self.db.audit(user, rig, action, detail)
        if rig in self._events:
            event = {"user": str(user)[:80], "rig": rig, "time": self.wall(), "action": str(action)[:40],
                     "detail": detail or {}}
            try:
                data = to_json(event)
            except (TypeError, ValueError):      # a detail that is no JSON object of plain values
                data = to_json({**event, "detail": {"unprintable": True}})
            if len(data) > MAX_DETAIL:
                data = to_json({**event, "detail": {"truncated": True}})
            self._events[rig].put(data)

    def _on_record_status(self, rig: str, sample: zenoh.Sample) -> None:
        """A recording started or stopped goes to the audit trail, under the rig's operator."""
        try:
            st = json.loads(sample.payload.to_bytes()[:MAX_QUERY_BYTES])
            now = str(st.get("file") or "")[:120] if st.get("recording") is True else ""
        except (ValueError, AttributeError):
            return
        with self._lock:
            was, self.recording[rig] = self.recording[rig], now
            who = self.books[rig].operator or ""
            if now and now != was:
                self._audit(who, rig, "recording_started", {"file": now})
            if was and now != was:
                self._audit(who, rig, "recording_stopped", {"file": was})

    def _publish(self, rig: str) -> None:
        self._pubs[rig].put(to_json(self._view(self.books[rig], self.clock())))

    def _view(self, book: LeaseBook, now: float) -> dict[str, Any]:
        """The book's view at lease-clock ``now``, its next booking in wall time as consoles show it."""
        view = book.view(now)
        if "next_booking" in view:
            view["next_booking"] += self.wall() - now
        return view

    def _act(self, rig: str, actions: list[tuple]) -> None:
        """Carry out a lease book's actions on the rig, and write them down."""
        k = keys.RigKeys(rig)
        book = self.books[rig]
        for a in actions:
            if a[0] == "grant":
                self._audit(a[1], rig, "lease_granted", {"epoch": a[2], "group": book.group})
            elif a[0] == "land":
                self._audit(book.operator, rig, "lease_ended", {"epoch": a[1], "why": a[2]})
                self._publish(rig)           # the rig learns the landing epoch first
                self._land(rig)
            elif a[0] == "kill":
                self._audit("access", rig, "killed", {"why": a[1]})
                self.session.put(k.kill, to_json({}))
            elif a[0] == "warn":
                self._audit(a[1], rig, "lease_warned", {"s_left": round(a[2])})
        if actions:
            self._publish(rig)

    def _land(self, rig: str) -> None:
        epoch = self.books[rig].epoch
        self.session.put(keys.RigKeys(rig).manoeuvre, to_json({"name": "land", "epoch": epoch,
                                                               "lease": lease_key(self.lease_secret, rig, epoch)}))

    def _lease_key(self, rig: str, name: str) -> dict[str, Any]:
        """The key of ``rig``'s current lease, for its operator ``name`` alone (under the lock)."""
        book = self.books[rig]
        if book.state != "leased":
            raise LabError(f"the rig is {book.state}: no lease holds it", code="no_lease")
        if book.operator != name:
            raise LabError("only the lease's operator gets its key", code="role")
        return {"ok": True, "epoch": book.epoch, "lease_key": lease_key(self.lease_secret, rig, book.epoch)}

    def _run(self) -> None:
        while not self._stop.wait(PUBLISH_EVERY_S):
            self.tick()

    def tick(self) -> None:
        """Expiry, idle, grace, claim, booked slots and landings of every rig at the clock's now
        (the service's thread does this every :data:`PUBLISH_EVERY_S`)."""
        with self._lock:                     # now read under the lock: no tick acts at a time already past
            now = self.clock()
            shift = self.wall() - now        # the lab's bookings are in wall time, the books on the lease clock
            for rig, book in self.books.items():
                book.bookings = [Booking(b["grp"], b["t_from"] - shift, b["t_to"] - shift)
                                 for b in self.db.bookings(rig, now + shift)]
                acts = book.tick(now)
                if book.state == "landing" and not self.armed[rig]:
                    acts += book.landed(now)
                elif book.state == "landing" and self.manoeuvre[rig] != "land":
                    self._land(rig)      # not landing yet (the epoch was not heard in time): again
                self._act(rig, acts)
                self._publish(rig)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for d in self._decl:
            d.undeclare()
        for p in (*self._pubs.values(), *self._events.values()):
            p.undeclare()

    # --- sign-in ------------------------------------------------------------------------
    def signin(self, rig: str, body: dict) -> dict[str, Any]:
        client = str(body.get("client", ""))[:200]
        if "resume" in body:
            user = self.db.session_user(str(body["resume"]))
            if not user:
                raise LabError("signed out or expired", code="token")
            return {"ok": True, "user": self._public(user)}
        if "signout" in body:
            user = self.db.session_user(str(body["signout"]))
            if user and self.db.end_session(str(body["signout"])):
                self._audit(user["name"], rig, "signed_out")
            return {"ok": True}
        if "invite" in body:
            claims = read_invite(self.secret, str(body["invite"]), self.wall())
            if claims["rig"] != rig or not self.db.use_invite(claims["jti"]):
                raise LabError("the invite was used already or is for another rig", code="token")
            name = f"guest-{claims['jti'][:8].replace('_', 'x').replace('-', 'x').lower()}"
            uid = self.db.add_user(name, "student", claims["group"])
            token = self.db.create_session(uid, min(GUEST_TTL_S, claims["to"] - self.wall()))
            self._audit(name, rig, "signed_in", {"by": "invite", "group": claims["group"], "client": client})
            return {"ok": True, "token": token, "user": self._public(self.db.user(name))}
        user = self.db.authenticate(str(body.get("name", ""))[:100], str(body.get("password", ""))[:300], client)
        if user is None:
            raise LabError("wrong name or password", code="signin")
        token = self.db.create_session(user["id"])
        self._audit(user["name"], rig, "signed_in", {"client": client})
        return {"ok": True, "token": token, "user": self._public(user)}

    @staticmethod
    def _public(user: dict[str, Any] | None) -> dict[str, Any]:
        return {k: user[k] for k in ("name", "role", "grp")} if user else {}

    # --- lease requests -----------------------------------------------------------------
    def request(self, rig: str, body: dict) -> dict[str, Any]:
        user = self.db.session_user(str(body.get("token", "")))
        if user is None:
            raise LabError("sign in first", code="token")
        do, now, book = body.get("do"), self.clock(), self.books[rig]
        ta = user["role"] in ("ta", "admin")
        if do in TA_ACTIONS and not ta:
            raise LabError(f"only a teaching assistant may {do}", code="role")
        with self._lock:
            acts: list[tuple] = []
            if do == "join":
                acts = book.join(user["name"], user["grp"], now)
            elif do == "leave":
                acts = book.leave(user["name"], now)
            elif do == "input":
                book.input(user["name"], now)
            elif do == "browsers":
                n = body.get("count")
                if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 100:
                    raise LabError("'count' must be an integer 0..100", code="malformed")
                book.browsers(user["name"], n, now)
            elif do == "end":
                acts = book.end(f"ended by {user['name']}", now)
            elif do == "extend":
                s = body.get("seconds")
                if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0 < s <= 4 * 3600:
                    raise LabError("'seconds' must be within 0..14400", code="malformed")
                book.extend(float(s), now)
                self._audit(user["name"], rig, "lease_extended", {"seconds": s})
            elif do == "hand_to":
                target = self.db.user(str(body.get("user", "")))
                if target is None:
                    raise LabError("no such user", code="malformed")
                acts = book.hand_to(target["name"], target["grp"], now)
            elif do == "kill":
                if not ta and user["name"] != book.operator:
                    raise LabError("only the operator or a teaching assistant may kill", code="role")
                self.session.put(keys.RigKeys(rig).kill, to_json({}))
                self._audit(user["name"], rig, "killed")
            elif do == "audit":
                return {"ok": True, "entries": self.db.audit_entries(rig=rig, limit=50)}
            elif do == "lease_key":
                return self._lease_key(rig, user["name"])
            elif do == "recordings":          # the lab's index, by role: a student's own leases', a TA's all
                return {"ok": True, "recordings": self.db.recordings(user, limit=RECORDINGS_LISTED),
                        "user": self._public(user)}
            else:
                raise LabError(f"unknown request {str(do)[:40]!r}", code="malformed")
            self._act(rig, acts)
            view = self._view(book, now)
        return {"ok": True, "lease": view, "place": book.place(user["name"], now), "user": self._public(user)}
