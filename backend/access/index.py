"""One index of every session: each rig's recordings written to the lab database as the bus tells of them.

:class:`SessionIndex` follows, for every rig of the lab, three keys any identity that receives
everything may hear (``helilab lab index`` runs it as the ``observer``):

=============================  =====================================================================
key                            what the index takes from it
=============================  =====================================================================
helilab/<rig>/record/status    ``recording`` and ``file``: a session starts and ends; ``messages``;
                               ``sessions``: files finished while nobody was indexing
helilab/<rig>/access/lease     the operator, group and lease epoch a session is recorded under
helilab/<rig>/status           the faults raised while it records
=============================  =====================================================================

A session is written when it ends (or when its recorder has been silent for
:data:`SILENT_S` while recording): rig, file, operator, group, epoch, start, duration, messages,
faults, and what ``facts(rig, file)`` adds (the file's size where the files are at hand).
Every payload is bounded and checked first; a bad one is counted and dropped.
"""

from __future__ import annotations

import calendar
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from backend.access.db import RECORDING_FILE, LabDB
from backend.access.fields import FieldError
from backend.bus import keys
from backend.bus.messages import MessageError, parse_bounded

log = logging.getLogger(__name__)
SILENT_S = 5.0
FILE_TIME = re.compile(r"-([0-9]{8})-([0-9]{6})-([0-9]{3})(?:-[0-9]{1,4})?\.mcap$")
MAX_PAYLOAD = 64 * 1024
Facts = Callable[[str, str], dict[str, Any]]


@dataclass
class _Open:
    """A session being recorded."""

    file: str
    start: float
    operator: str
    group: str
    epoch: int | None
    faults: set[str] = field(default_factory=set)
    messages: int | None = None
    heard: float = 0.0


@dataclass
class _Rig:
    lease: tuple[str, str, int | None] = ("", "", None)
    open: _Open | None = None


def file_start(file: str) -> float:
    """The start time (epoch s, UTC) a recorder's file name carries: ``<rig>-YYYYmmdd-HHMMSS-mmm.mcap``."""
    m = FILE_TIME.search(file)
    if m is None:
        raise ValueError(f"{file[:80]!r} carries no start time")
    t = time.strptime(m.group(1) + m.group(2), "%Y%m%d%H%M%S")
    ms = m.group(3)
    return calendar.timegm(t) + int(ms) / 1000.0


class SessionIndex:
    """Writes each rig's finished sessions to ``db``; :meth:`tick` closes sessions whose recorder went silent."""

    def __init__(self, session: zenoh.Session, db: LabDB, rigs: list[str], facts: Facts | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.db, self.clock = db, clock
        self.facts: Facts = facts or (lambda rig, file: {})
        self.rigs = {r: _Rig() for r in rigs}
        self.dropped = 0
        self._lock = threading.Lock()
        self._subs = []
        for rig in rigs:
            k = keys.RigKeys(rig)
            for key, handler in ((k.record_status, self.on_record_status), (k.key("access/lease"), self.on_lease),
                                 (k.status, self.on_status)):
                self._subs.append(session.declare_subscriber(
                    key, lambda s, rig=rig, h=handler: self._safe(h, rig, s.payload.to_bytes())))

    def _safe(self, handler: Callable[[str, dict], None], rig: str, data: bytes) -> None:
        try:
            handler(rig, parse_bounded(data[:MAX_PAYLOAD + 1], "index", MAX_PAYLOAD, 4, finite=True))
        except (MessageError, FieldError, ValueError, TypeError) as exc:
            self.dropped += 1
            log.debug("dropped a payload of %s: %s", rig, exc)

    # --- what the bus says ----------------------------------------------------------------
    def on_lease(self, rig: str, body: dict) -> None:
        op, grp, epoch = body.get("operator") or "", body.get("group") or "", body.get("epoch")
        if not isinstance(op, str) or not isinstance(grp, str) or len(op) > 64 or len(grp) > 64:
            raise ValueError("operator and group must be short strings")
        if isinstance(epoch, bool) or not isinstance(epoch, int):
            epoch = None
        with self._lock:
            self.rigs[rig].lease = (op, grp, epoch)
            cur = self.rigs[rig].open
            if cur is not None and not cur.operator and op:     # a lease granted while recording
                cur.operator, cur.group, cur.epoch = op, grp, epoch

    def on_status(self, rig: str, body: dict) -> None:
        faults = body.get("faults")
        if not isinstance(faults, list) or len(faults) > 16 or not all(isinstance(f, str) and len(f) <= 32 for f in faults):
            raise ValueError("faults must be a short list of names")
        with self._lock:
            cur = self.rigs[rig].open
            if cur is not None:
                cur.faults.update(f for f in faults if f.isidentifier())

    def on_record_status(self, rig: str, body: dict) -> None:
        recording, file, messages = body.get("recording"), body.get("file") or "", body.get("messages")
        sessions = body.get("sessions") or []
        if not isinstance(recording, bool) or not isinstance(file, str) or not isinstance(sessions, list):
            raise ValueError("recording, file, sessions have the wrong types")
        if isinstance(messages, bool) or not isinstance(messages, int) or messages < 0:
            messages = None
        now = self.clock()
        finished: list[_Open] = []
        with self._lock:
            st = self.rigs[rig]
            cur = st.open
            if cur is not None and (not recording or file != cur.file):
                if messages is not None and not recording:
                    cur.messages = messages
                finished.append(cur)
                st.open = cur = None
            if recording and file and cur is None and RECORDING_FILE.fullmatch(file):
                op, grp, epoch = st.lease
                st.open = cur = _Open(file, now, op, grp, epoch, heard=now)
            if cur is not None:
                cur.heard = now
                cur.messages = messages if messages is not None else cur.messages
        for done in finished:
            self._write(rig, done, now)
        self._catch_up(rig, [s for s in sessions[:100] if isinstance(s, str)], file if recording else "")

    def _catch_up(self, rig: str, sessions: list[str], recording: str) -> None:
        """Files a recorder lists that the index lacks (finished while no index ran): what is known."""
        missing = [s for s in sessions if s != recording and RECORDING_FILE.fullmatch(s)]
        if not missing:
            return
        have = self.db.indexed_files(rig)
        for name in missing:
            if name not in have:
                try:
                    self.db.index_recording(rig, name, file_start(name), **self._facts(rig, name))
                except (FieldError, ValueError) as exc:
                    self.dropped += 1
                    log.debug("not indexed: %s: %s", name, exc)

    def _facts(self, rig: str, file: str) -> dict[str, Any]:
        try:
            got = self.facts(rig, file)
        except OSError:
            return {}
        return {k: v for k, v in got.items() if k in ("size", "duration_s", "messages")}

    def _write(self, rig: str, s: _Open, now: float) -> None:
        try:
            start = file_start(s.file)
        except ValueError:
            start = s.start
        facts = {"duration_s": round(max(0.0, s.heard - s.start), 3), **self._facts(rig, s.file)}
        try:
            self.db.index_recording(rig, s.file, start, operator=s.operator, group=s.group, epoch=s.epoch,
                                    messages=s.messages, faults=sorted(s.faults)[:16], **facts)
            log.info("indexed %s (%s, %.1f s)", s.file, s.operator or "no operator", facts["duration_s"])
        except FieldError as exc:
            self.dropped += 1
            log.warning("could not index %s: %s", s.file, exc)

    def tick(self) -> None:
        """Close every session whose recorder has not said a word for :data:`SILENT_S`."""
        now = self.clock()
        gone = []
        with self._lock:
            for rig, st in self.rigs.items():
                if st.open is not None and now - st.open.heard > SILENT_S:
                    gone.append((rig, st.open))
                    st.open = None
        for rig, s in gone:
            self._write(rig, s, now)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
