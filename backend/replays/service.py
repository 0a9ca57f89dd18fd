"""The replay service on the bus (``helilab replays``): the lab's replay slots, started for the lobby.

The lobby asks; the router lets no other identity ask (``lobby`` in :data:`backend.access.acl.GRANTS`)
and no other answer (``replays``). The service trusts the lobby no further than that: the user the
lobby names must be the one the session token it passes belongs to (the lease authority says whose
it is), and the recording one that user may see (their own leases', for staff any), today's rule.

==========================  =========  ========================================================
key                         kind       payload
==========================  =========  ========================================================
helilab/lab/replay/start    queryable  ``{"user", "token", "rig", "file"}``; replies in turn ``{"ok": true,
                                       "state": "fetching"|"starting"|"ready", "slot", "claim",
                                       "replaced", "url", "idle_s"}`` (ready: the console serves at ``url``),
                                       or one error
helilab/lab/replay/stop     queryable  ``{"user", "token", "slot", "claim"}``: ``{"ok": true, "stopped": bool}``
helilab/lab/replay/list     queryable  ``{}``: ``{"ok": true, "slots": [{"slot", "url", "owner", "claim"}],
                                       "idle_s"}``
==========================  =========  ========================================================

A refusal is the bus's one error reply (:func:`~backend.bus.replies.reply_error`, a Zenoh error
reply ``{"ok": false, "error": {"code", "field", "message"}}``, the codes those of
:data:`~backend.errors.CODES`): ``malformed`` (a field missing, unknown or not as it must be, which
``field`` names), ``user`` (the token is not that user's, or signed out), ``recording`` (not one of
the user's recordings), ``authority`` (the lease authority did not answer), ``busy`` (every slot is
held), ``starting`` (that user's previous start still runs), ``moved`` (the claim was stopped or
replaced while it started), ``console`` (the replay's console did not start), ``failed`` (the fetch
or the file), ``internal``. A start's refusal is its last reply, after any of its steps.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import zenoh

from backend.access.fields import FieldError, check_name
from backend.bus import record_files
from backend.bus.keys import RigKeys, lab_key
from backend.bus.messages import parse_bounded, to_json
from backend.bus.replies import LabError, ask, reply_error, respond, serve
from backend.replays.pool import MAX_SLOTS, ReplaySlots

log = logging.getLogger(__name__)

MAX_REQUEST_BYTES = 4096
MAX_TOKEN = 512
MAX_REPLY_BYTES = 4 * 2**20      # the lease authority's list of at most 200 recordings
ASK_TIMEOUT_S = 10.0
STAFF = ("ta", "admin")
# each request's fields, every one required and no other allowed
LIMITS: dict[str, Any] = {"max_bytes": MAX_REQUEST_BYTES, "max_depth": 2, "finite": True}   # of a request's JSON
FIELDS = {"start": ("user", "token", "rig", "file"), "stop": ("user", "token", "slot", "claim"), "list": ()}


class RequestError(LabError):
    """A request refused: its ``code`` (one of :data:`~backend.errors.CODES`), the ``field`` at fault
    (empty when none is) and the ``message`` the lobby shows."""

    def __init__(self, code: str, message: str, field: str = "") -> None:
        super().__init__(message, field, code)


def _int(body: dict[str, Any], name: str, low: int, high: int) -> int:
    v = body[name]
    if not isinstance(v, int) or isinstance(v, bool) or not low <= v <= high:
        raise RequestError("malformed", f"{name!r} must be an integer {low}..{high}", name)
    return v


def check_request(kind: str, body: dict[str, Any], rigs: list[str]) -> dict[str, Any]:
    """``body`` of a ``kind`` request (:data:`FIELDS`) with every field checked, else :class:`RequestError`."""
    want = FIELDS[kind]
    unknown, missing = sorted(set(body) - set(want)), [f for f in want if f not in body]
    if unknown or missing:
        raise RequestError("malformed", f"a {kind} request has the fields {', '.join(want) or 'none'}"
                                        + (f"; unknown: {', '.join(map(repr, unknown))[:200]}" if unknown else "")
                                        + (f"; missing: {', '.join(missing)}" if missing else ""),
                           (unknown or missing)[0])
    out = dict(body)
    if "user" in want:
        try:
            check_name(body["user"], "user")
        except FieldError as exc:
            raise RequestError("malformed", exc.message, exc.field) from None
        token = body["token"]
        if not isinstance(token, str) or not 0 < len(token) <= MAX_TOKEN or not token.isascii() \
                or not token.isprintable():
            raise RequestError("malformed", f"'token' must be 1-{MAX_TOKEN} printable ASCII characters", "token")
    if "rig" in want:
        if body["rig"] not in rigs:
            raise RequestError("malformed", f"'rig' must be a rig of this lab: {', '.join(rigs)}", "rig")
        try:
            record_files.check_recording_name(body["file"], body["rig"])
        except record_files.RecordFilesError as exc:
            raise RequestError("malformed", f"'file': {exc}", "file") from None
    if "slot" in want:
        out["slot"], out["claim"] = _int(body, "slot", 1, MAX_SLOTS), _int(body, "claim", 0, 2**31)
    return out


def may_replay(user: dict[str, Any], rows: list[Any], rig: str, file: str) -> bool:
    """Whether ``user`` (the lease authority's ``name``, ``role``) may replay ``file`` of ``rig``: it is
    in the list the authority gave them, and (a student) recorded under their own lease."""
    staff = user.get("role") in STAFF
    return any(isinstance(r, dict) and r.get("rig") == rig and r.get("file") == file
               and (staff or r.get("operator") == user.get("name")) for r in rows)


class ReplayService:
    """The three queryables of the module text for ``pool``, the lab's ``rigs``. ``ask`` queries the
    lease authority (key, body) -> its answer, a refusal raised as :class:`LabError` (as
    :func:`~backend.bus.replies.ask`); ``fetch`` fetches a recording (rig, file) -> bytes: the bus's
    own by default, a test's stand-ins otherwise."""

    def __init__(self, session: zenoh.Session, pool: ReplaySlots, rigs: list[str],
                 ask: Callable[[str, dict[str, Any]], dict[str, Any]] | None = None,
                 fetch: Callable[[str, str], bytes] | None = None) -> None:
        self.session, self.pool, self.rigs = session, pool, list(rigs)
        self.ask = ask or self._ask
        self.fetch = fetch or (lambda rig, file: record_files.fetch_file(
            session, rig, file, "mcap", max_bytes=record_files.MAX_FILE_BYTES))
        self.closed = threading.Event()
        self._quick = ThreadPoolExecutor(max_workers=2, thread_name_prefix="helilab-replays")    # stops
        self._decl = [serve(session, lab_key("replay_list"), self.listing, "replay list", **LIMITS),
                      session.declare_queryable(lab_key("replay_stop"), self._on_stop),
                      session.declare_queryable(lab_key("replay_start"), self._on_start)]

    # --- the bus ------------------------------------------------------------------------
    def _on_start(self, query: zenoh.Query) -> None:
        """A Zenoh thread: check the start, refuse it at once or hand it to the pool's threads."""
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            req = check_request("start", parse_bounded(raw, "replay start", **LIMITS), self.rigs)
            if self.pool.submit(req["user"], self._stream, query, req):
                return
            raise RequestError("starting", "your replay is being started: wait for its link")
        except LabError as exc:
            reply_error(query, exc)
        query.drop()

    def _stream(self, query: zenoh.Query, req: dict[str, Any]) -> Callable[[], None]:
        """Run the start, each of its steps a reply; what it refuses or what goes wrong is the last, an
        error reply (a thread of the pool's). The last reply is returned to be sent once the pool has
        released the user's start, so an asker who hears it may start again at once."""
        def send(obj: dict[str, Any]) -> None:
            query.reply(query.key_expr, to_json(obj))

        ready: dict[str, Any] | None = None
        refusal: LabError | None = None
        try:
            ready = self.start(send, req)
        except LabError as exc:
            refusal = exc
        except Exception:                          # noqa: BLE001: a reply always goes out
            log.exception("a replay start failed")
            refusal = LabError("see the replay service's log", code="internal")

        def finish() -> None:
            try:
                if refusal is not None:
                    reply_error(query, refusal)
                else:
                    send(ready)
            except Exception:                      # noqa: BLE001: the asker then hears a timeout
                log.exception("the last reply of a replay start failed")
            finally:
                query.drop()
        return finish

    def _on_stop(self, query: zenoh.Query) -> None:
        """A Zenoh thread: a stop is answered on a thread of the service's (it asks the lease authority)."""
        self._quick.submit(self._answer_stop, query)

    def _answer_stop(self, query: zenoh.Query) -> None:
        try:
            respond(query, lambda body: self.stop(check_request("stop", body, self.rigs)), "replay stop", **LIMITS)
        finally:
            query.drop()

    def _ask(self, key: str, body: dict[str, Any]) -> dict[str, Any]:
        return ask(self.session, key, body, ASK_TIMEOUT_S, "the lease authority", MAX_REPLY_BYTES)

    def vouch(self, user: str, token: str, rig: str) -> tuple[dict[str, Any], list[Any]]:
        """The lease authority's account of ``token`` and the recordings it may see, if ``token`` is
        ``user``'s; else :class:`RequestError`."""
        key = RigKeys(rig).key("access/request")
        try:
            reply = self.ask(key, {"token": token, "do": "recordings"})
        except LabError as exc:
            if exc.code in ("timeout", "reply"):           # nobody answered, or not as the wire promises
                log.warning("%s: %s", key, exc.message)
                raise RequestError("authority", "the lease authority did not answer") from None
            raise RequestError("user", f"the lease authority refused {user}'s session: {exc.message[:200]}",
                               "token") from None
        who, rows = reply.get("user"), reply.get("recordings")
        if not isinstance(who, dict) or who.get("name") != user or not isinstance(rows, list):
            raise RequestError("user", f"the session is not {user}'s", "user")
        return who, rows

    # --- the requests -------------------------------------------------------------------
    def start(self, reply: Callable[[dict[str, Any]], None], req: dict[str, Any]) -> dict[str, Any]:
        """Check the user's right, claim a slot, fetch the recording, start its replay, and say so at
        each step; returns the last word, the console's address once it serves (a thread of the pool's)."""
        user, rig, file = req["user"], req["rig"], req["file"]
        who, rows = self.vouch(user, req["token"], rig)
        if not may_replay(who, rows, rig, file):
            raise RequestError("recording", f"{file} is not one of {user}'s recordings", "file")
        claim = self.pool.claim(user)
        if claim is None:
            n = len(self.pool.slots)
            raise RequestError("busy", f"all {n} replay slot{'s' * (n != 1)} are busy: try again later (a replay "
                                       "ends when nobody has had its console open for a while)")
        slot, gen, replaced = claim
        head = {"ok": True, "slot": slot.number, "claim": gen, "replaced": replaced, "url": slot.url,
                "idle_s": self.pool.settings.idle_s}
        reply({**head, "state": "fetching"})
        try:
            content = self.fetch(rig, file)
            started = self.pool.start(slot, gen, rig, content)
            del content
            if not started:
                raise RequestError("moved", "the replay was stopped or replaced while it started")
            reply({**head, "state": "starting"})
            ready = self.pool.wait_ready(slot, gen, closed=self.closed.is_set)
        except RequestError:
            raise
        except (ValueError, TimeoutError, OSError) as exc:
            self.pool.release(slot, gen)
            raise RequestError("failed", str(exc)[:200]) from None
        except BaseException:
            self.pool.release(slot, gen)            # never a slot held by nothing
            raise
        if not ready:
            self.pool.release(slot, gen)
            raise RequestError("console", "the replay's console did not start: try again")
        log.info("replay %d of %s/%s for %s ready at %s", slot.number, rig, file, user, slot.url)
        return {**head, "state": "ready"}

    def listing(self, body: dict[str, Any]) -> dict[str, Any]:
        """The slots, who holds each, and how long a replay nobody watches lives."""
        check_request("list", body, self.rigs)
        return {"ok": True, "slots": self.pool.table(), "idle_s": self.pool.settings.idle_s}

    def stop(self, req: dict[str, Any]) -> dict[str, Any]:
        """Stop the user's replay of that claim (a user's own only; a stale claim stops nothing)."""
        self.vouch(req["user"], req["token"], self.rigs[0])
        return {"ok": True, "stopped": self.pool.stop(req["slot"], req["claim"], req["user"])}

    def close(self) -> None:
        """Stop answering, then every replay."""
        self.closed.set()
        for d in self._decl:
            d.undeclare()
        self._quick.shutdown(wait=False, cancel_futures=True)
        self.pool.close()
