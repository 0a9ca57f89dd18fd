"""The lease authority on the bus: sign-in, the queue and leases of its rigs, the audit trail.

One process (``helilab access``) owns the lab database and a :class:`~backend.access.leases.LeaseBook`
per rig. Consoles never open the database: they ask this service over the bus.

=================================  ==========  ====================================================
key                                kind        payload
=================================  ==========  ====================================================
helilab/<rig>/access/signin        queryable   ``{"name", "password", "client"}``, ``{"invite", "client"}``,
                                               ``{"resume": token}`` or ``{"signout": token}``
helilab/<rig>/access/request       queryable   ``{"token", "do": join|leave|input|browsers|end|extend|
                                               hand_to|clear|kill|audit|
                                               recordings|lease_key, ...}``
helilab/<rig>/access/lease         put, 2 Hz   the lease: state, operator, epoch, time left, queue
helilab/<rig>/access/event         put         every audit entry as it is written: ``{"user", "rig",
                                               "time", "action", "detail"}`` (recordings keep them)
=================================  ==========  ====================================================

Replies are ``{"ok": true, ...}`` or the bus's one error reply (:mod:`backend.bus.replies`, a Zenoh
error reply) ``{"ok": false, "error": {"code", "field", "message"}}`` with the codes ``signin`` (a
wrong name or password: one message for both), ``throttled``, ``token`` (expired, tampered, used),
``role`` (not allowed for this user), ``armed`` (a TA's clear of a rig still armed), ``no_lease``
(a TA's request made under an older lease, sent again), ``malformed``. ``lease_key`` answers the
operator alone with ``epoch`` and ``lease_key``, the key of the current lease
(:func:`backend.access.rights.lease_key`, from the lab file's ``lease_secret``), which every
lease-needing write to the rig carries. Ending a lease sends the rig ``cmd/manoeuvre`` ``land``
with the landing epoch and its key; the next user gets the rig once its status says it is
disarmed, at rest on the table and its loop healthy (:func:`~backend.access.leases.rig_problem`);
a rig that does not pass within the policy's ``check_s`` is quarantined until a TA clears it. Every
refusal of a request is audited (``refused``, at most :data:`REFUSALS_AUDITED` a second a rig).

Password sign-ins are hashed by one worker (:mod:`backend.access.signins`): no request waits
behind a hash. ``browsers`` reports may carry ``source`` (the console) and ``seq`` (its count of
reports): an older one arriving late, or one sent again, changes nothing; a ``join`` with
``"present": true`` (sent from a page of the user) counts as an open browser.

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
from backend.access.leases import Booking, LeaseBook, LeasePolicy, rig_problem
from backend.access.rights import lease_key
from backend.access.signins import SigninQueue
from backend.access.tokens import read_invite
from backend.bus import keys
from backend.bus.messages import MAX_QUERY_BYTES, encoding, to_json
from backend.bus.replies import LabError, serve

log = logging.getLogger(__name__)
PUBLISH_EVERY_S = 0.5
GUEST_TTL_S = 4 * 3600
TA_ACTIONS = ("end", "extend", "hand_to", "clear", "audit")
EPOCH_CHECKED = ("end", "extend", "hand_to", "clear")     # a TA's request may name the lease it was made under
REFUSALS_AUDITED = 5          # refusals written to the audit trail a second, a rig (a flood is counted)
MAX_SOURCES = 4096            # (user, console) presence sequences kept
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
                 wall: Callable[[], float] = time.time, lease_secret: str = "",
                 cameras: tuple[str, ...] | list[str] = ()) -> None:
        self.session, self.db, self.secret, self.clock, self.wall = session, db, secret, clock, wall
        self.lease_secret = lease_secret          # the lab file's: makes each lease's key
        self.books = {r: LeaseBook(r, policy) for r in rigs}
        self.armed: dict[str, bool] = {r: False for r in rigs}       # from each rig's status
        self.manoeuvre: dict[str, str] = {r: "" for r in rigs}
        self.recording: dict[str, str] = {r: "" for r in rigs}      # the file each rig's recorder writes
        self.status: dict[str, tuple[float, dict[str, Any]]] = {}   # rig -> (lease clock heard, status)
        self.cameras = {r: False for r in cameras if r in self.books}  # a rig with a camera -> its token seen
        self._seqs: dict[tuple[str, str, str], int] = {}            # (rig, user, console) -> last browsers seq
        self._refusals: dict[str, tuple[float, int]] = {}           # rig -> (second, refusals in it)
        self._lock = threading.RLock()
        self._signins = SigninQueue(LIMITS)
        self._pubs, self._events, self._decl = {}, {}, []
        for rig in rigs:
            ak = access_keys(rig)
            self._pubs[rig] = session.declare_publisher(ak["lease"], encoding=encoding("json", "Lease"), express=True)
            self._events[rig] = session.declare_publisher(ak["event"], encoding=encoding("json", "AccessEvent"))
            self._decl += [
                session.declare_queryable(ak["signin"], lambda q, rig=rig, key=ak["signin"]: self._signins.on_query(
                    q, lambda body: self.signin(rig, body), key)),
                serve(session, ak["request"], lambda body, rig=rig: self.request(rig, body), "access", **LIMITS),
                session.declare_subscriber(keys.RigKeys(rig).status, lambda s, rig=rig: self._on_status(rig, s)),
                session.declare_subscriber(keys.RigKeys(rig).record_status,
                                           lambda s, rig=rig: self._on_record_status(rig, s)),
            ]
            if rig in self.cameras:            # its camera's token: present while the camera runs
                self._decl.append(session.liveliness().declare_subscriber(
                    keys.RigKeys(rig).camera_alive, lambda s, rig=rig: self._on_camera(rig, s), history=True))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="helilab-access", daemon=True)
        self._thread.start()

    # --- the bus ------------------------------------------------------------------------
    def _on_status(self, rig: str, sample: zenoh.Sample) -> None:
        try:
            st = json.loads(sample.payload.to_bytes()[:MAX_QUERY_BYTES])
        except ValueError:
            return
        self.rig_status(rig, st)

    def _on_camera(self, rig: str, sample: zenoh.Sample) -> None:
        """The rig's camera token came (the camera runs) or went (it stopped: one assignment)."""
        self.cameras[rig] = sample.kind == zenoh.SampleKind.PUT

    def rig_status(self, rig: str, st: Any) -> None:
        """The rig's status (the loop's, 10 Hz): armed, its manoeuvre, and what the hand-over checks."""
        if not isinstance(st, dict) or rig not in self.books:
            return
        self.manoeuvre[rig] = str(st.get("manoeuvre") or "")[:40]
        self.armed[rig] = bool(st.get("armed")) or bool(self.manoeuvre[rig])
        self.status[rig] = (self.clock(), st)

    def _condition(self, rig: str, now: float) -> tuple[str, list[str]]:
        """What stops a grant on ``rig`` now, and the latched faults to name (see :func:`rig_problem`)."""
        heard = self.status.get(rig)
        problem, faults = rig_problem(heard[1] if heard else None, now - heard[0] if heard else float("inf"))
        if not problem and self.cameras.get(rig) is False:
            problem = "the rig's camera is not running"
        return problem, faults

    def _observe(self, rig: str, now: float) -> list[tuple]:
        """The rig's condition, told to its book (before any decision of it)."""
        return self.books[rig].observe(self.armed[rig], self._condition(rig, now)[0], now)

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

    def _act(self, rig: str, actions: list[tuple], who: str = "access") -> None:
        """Carry out a lease book's actions on the rig, and write them down (``who``: the user
        whose request led to them, or the authority's own rules)."""
        k = keys.RigKeys(rig)
        book = self.books[rig]
        if any(a[0] == "grant" for a in actions):
            self._publish(rig)               # the rig and the consoles hear the new epoch before anything else
        for a in actions:
            if a[0] == "grant":
                self._audit(a[1], rig, "lease_granted", {"epoch": a[2], "group": book.group})
            elif a[0] == "land":
                self._audit(book.operator or who, rig, "lease_ended", {"epoch": a[1], "why": a[2]})
                self._publish(rig)           # the rig learns the landing epoch first
                self._land(rig)
            elif a[0] == "kill":
                self._audit("access", rig, "killed", {"why": a[1]})
                self.session.put(k.kill, to_json({}))
            elif a[0] == "warn":
                self._audit(a[1], rig, "lease_warned", {"s_left": round(a[2])})
            else:
                self._audit_check(rig, a, who)
        if actions:
            self._publish(rig)

    def _audit_check(self, rig: str, action: tuple, who: str) -> None:
        """The hand-over's check: started or found something, passed, quarantined, cleared by a TA."""
        if action[0] == "check":
            self._audit("access", rig, "rig_checking", {"found": action[1]})
        elif action[0] == "checked":
            self._audit("access", rig, "rig_checked", {"faults": self._condition(rig, self.clock())[1]})
        elif action[0] == "quarantine":
            self._audit("access", rig, "rig_quarantined", {"reason": action[1]})
        elif action[0] == "cleared":
            self._audit(who, rig, "rig_cleared", {"reason": action[1]})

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
                acts = self._observe(rig, now)   # a landed rig checked, a checked one granted
                acts += book.tick(now)
                if book.state == "landing" and self.manoeuvre[rig] != "land" and not any(a[0] == "land" for a in acts):
                    self._land(rig)      # not landing yet (the epoch was not heard in time): again
                self._act(rig, acts)
                self._publish(rig)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._signins.close()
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
        """One lease request; a refusal is audited (``refused``) and changes nothing."""
        do = str(body.get("do"))[:40]
        user = self.db.session_user(str(body.get("token", "")))
        try:
            if user is None:
                raise LabError("sign in first", code="token")
            return self._request(rig, user, body)
        except LabError as exc:
            self._refused(rig, user["name"] if user else "?", do, exc)
            raise

    def _refused(self, rig: str, who: str, do: str, exc: LabError) -> None:
        """Audit a refusal, at most :data:`REFUSALS_AUDITED` a second a rig (a flood is counted, not written)."""
        second = int(self.clock())
        with self._lock:
            at, n = self._refusals.get(rig, (second, 0))
            n = n + 1 if at == second else 1
            self._refusals[rig] = (second, n)
            if n <= REFUSALS_AUDITED:
                self._audit(who, rig, "refused", {"do": do, "code": exc.code, "why": str(exc.message)[:200]})

    def _request(self, rig: str, user: dict[str, Any], body: dict) -> dict[str, Any]:
        do, now, book = body.get("do"), self.clock(), self.books[rig]
        ta = user["role"] in ("ta", "admin")
        if do in TA_ACTIONS and not ta:
            raise LabError(f"only a teaching assistant may {do}", code="role")
        named = body.get("user")
        if do != "hand_to" and named is not None and named != user["name"]:
            raise LabError(f"the token is {user['name']}'s: a request for another user needs their own sign-in",
                           code="token")
        if do == "audit":
            return {"ok": True, "entries": self.db.audit_entries(rig=rig, limit=50)}
        if do == "lease_key":
            with self._lock:
                return self._lease_key(rig, user["name"])
        if do == "recordings":          # the lab's index, by role: a student's own leases', a TA's all
            return {"ok": True, "recordings": self.db.recordings(user, limit=RECORDINGS_LISTED),
                    "user": self._public(user)}
        with self._lock:
            if do in EPOCH_CHECKED and "epoch" in body and body["epoch"] != book.epoch:
                raise LabError(f"the request was made under lease {str(body['epoch'])[:20]}; the rig's is now "
                               f"{book.epoch} (sent again, or stale): nothing done", code="no_lease")
            acts = self._observe(rig, now) + self._do(rig, user, do, body, now)
            self._act(rig, acts, user["name"])
            view = self._view(book, now)
        return {"ok": True, "lease": view, "place": book.place(user["name"], now), "user": self._public(user)}

    def _do(self, rig: str, user: dict[str, Any], do: Any, body: dict, now: float) -> list[tuple]:
        """One request's change of the book (the lock held); its actions."""
        book, name = self.books[rig], user["name"]
        if do == "join":
            if body.get("present") is True:        # sent from a page of the user: that page is open
                book.browsers(name, 1, now)
            return book.join(name, user["grp"], now)
        if do == "leave":
            return book.leave(name, now)
        if do == "input":
            book.input(name, now)
        elif do == "browsers":
            self._browsers(rig, name, body, now)
        elif do == "end":
            self._leased(book, do)
            return book.end(f"ended by {name}", now)
        elif do == "extend":
            s = body.get("seconds")
            if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0 < s <= 4 * 3600:
                raise LabError("'seconds' must be within 0..14400", code="malformed")
            self._leased(book, do)
            book.extend(float(s), now)
            self._audit(name, rig, "lease_extended", {"seconds": s})
        elif do == "hand_to":
            return self._hand_to(rig, user, body, now)
        elif do == "clear":
            return self._clear(rig, name, now)
        elif do == "kill":
            if user["role"] not in ("ta", "admin") and name != book.operator:
                raise LabError("only the operator or a teaching assistant may kill", code="role")
            self.session.put(keys.RigKeys(rig).kill, to_json({}))
            self._audit(name, rig, "killed")
        else:
            raise LabError(f"unknown request {str(do)[:40]!r}", code="malformed")
        return []

    @staticmethod
    def _leased(book: LeaseBook, do: str) -> None:
        """A TA's end or extend acts on a lease: on a rig nobody holds it says so, and does nothing."""
        if book.state != "leased":
            raise LabError(f"the rig is {book.state}: there is no lease to {do}", code="not_leased")

    def _browsers(self, rig: str, name: str, body: dict, now: float) -> None:
        """How many pages ``name`` has open in one console; with ``source`` and ``seq``, a report
        older than one already taken (late, or sent again) changes nothing."""
        n, seq, source = body.get("count"), body.get("seq"), body.get("source")
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 100:
            raise LabError("'count' must be an integer 0..100", code="malformed")
        if seq is not None or source is not None:
            if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < 2 ** 53 \
                    or not isinstance(source, str) or not 0 < len(source) <= 64:
                raise LabError("'seq' must be an integer and 'source' a short name, both or neither", code="malformed")
            key = (rig, name, source)
            if self._seqs.get(key, -1) >= seq:
                return
            if len(self._seqs) >= MAX_SOURCES:
                self._seqs.clear()
            self._seqs[key] = seq
        self.books[rig].browsers(name, n, now)

    def _hand_to(self, rig: str, user: dict[str, Any], body: dict, now: float) -> list[tuple]:
        """A TA hands the rig to a user: one who exists (queued first if they were not); the
        operator holding it already is refused (a hand-over sent twice lands nobody's rig)."""
        book = self.books[rig]
        target = self.db.user(str(body.get("user", ""))[:100])
        if target is None:
            raise LabError("no such user", code="malformed", field="user")
        if book.state == "leased" and target["name"] == book.operator:
            raise LabError(f"{target['name']} holds the rig already: nothing handed over", code="malformed",
                           field="user")
        queued = any(u == target["name"] for u, _ in book.queue)
        self._audit(user["name"], rig, "hand_to", {"to": target["name"], "was_queued": queued, "state": book.state})
        return book.hand_to(target["name"], target["grp"], now)

    def _clear(self, rig: str, name: str, now: float) -> list[tuple]:
        """A TA clears a quarantined rig: refused while it is armed (land or kill it first)."""
        book = self.books[rig]
        if book.state != "quarantined":
            raise LabError(f"the rig is {book.state}, not quarantined: nothing to clear", code="malformed")
        if self.armed[rig]:
            raise LabError("the rig is still armed: land or kill it before clearing it", code="armed")
        return book.clear(now)
