"""The recorder process's service: record a rig's bus, start and stop on command, status with the sessions.

The service records the bus as it is; channels derived from it (the 3D panel's transforms and
scene) come from a *derive* factory its caller passes in (``helilab record`` passes the rig's),
one fresh derivation per session, run on the writer's thread.
"""

from __future__ import annotations

import datetime as _dt
import hmac
import json
import logging
import queue
import threading
import time
from pathlib import Path
from collections.abc import Callable
from typing import Any, BinaryIO

import zenoh

from backend.bus import keys
from backend.bus.commands import lease_key
from backend.bus.messages import MAX_QUERY_BYTES, MessageError, encoding, from_json, parse_bounded, to_json
from backend.bus.replies import LabError, ask
from backend.bus.version import SOFTWARE
from backend.recording.files import RecordFiles
from backend.recording.stamps import Stamper
from backend.recording.writer import Derive, McapRecorder, create_session_file

log = logging.getLogger(__name__)
LEASE_STATES = ("free", "leased", "landing")
COMMAND_DEPTH = 64        # record commands waiting for the one thread that carries them out, in order
MAX_FAULTS = 64           # distinct fault names kept for a session's end record


def record_session(session: zenoh.Session, rig: str, path: Path, metadata: dict[str, str],
                   fh: BinaryIO | None = None, derive: Derive | None = None) -> McapRecorder:
    """Start recording every key of ``rig``; returns the recorder (``close`` it to finish).

    ``fh`` is the file :func:`create_session_file` made for ``path``; ``derive``, when given,
    adds derived channels (see :class:`McapRecorder`).
    """
    rec = McapRecorder(path, rig, metadata, fh, derive, live=True)     # bus callbacks never wait

    stamp = Stamper()        # the file's one time base (backend.recording.stamps)

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if keys.suffix(key) in keys.NOT_RECORDED:      # the same ticks again, batched
            return
        data, log_ns, publish_ns = stamp(key, sample.payload.to_bytes(), time.time_ns())
        rec.put(key, data, log_ns=log_ns, publish_ns=publish_ns)

    rec.subscriber = session.declare_subscriber(keys.RigKeys(rig).all, on_sample)
    return rec


def rig_metadata(session: zenoh.Session, rig: str, lease: dict[str, Any] | None = None) -> dict[str, str]:
    """The metadata record: the rig's active configuration and design, software, start time, and the
    session (``operator``, ``group``, ``lease_epoch``: the lease in force at the start; -1 without)."""
    lease = lease or {}
    meta = {"rig": rig, "software": SOFTWARE,
            "start_time": _dt.datetime.now(_dt.timezone.utc).isoformat(), "start_epoch_s": repr(time.time()),
            "operator": str(lease.get("operator", "")), "group": str(lease.get("group", "")),
            "lease_epoch": str(lease.get("epoch", -1))}
    try:
        body = ask(session, keys.RigKeys(rig).config, timeout=3.0, who="the configuration service")
    except LabError:
        return meta
    meta["config"] = json.dumps(body.get("config", {}))
    meta["design"] = json.dumps(body.get("design", {}))
    meta["params"] = json.dumps(body.get("design", {}).get("params", {}))
    return meta


def parse_lease(data: bytes) -> dict[str, Any] | None:
    """``state``, ``operator``, ``group``, ``epoch`` of an ``access/lease`` message; None if malformed."""
    try:
        obj = parse_bounded(data, "lease", MAX_QUERY_BYTES, 4, finite=True)
    except MessageError:
        return None
    epoch, state = obj.get("epoch"), obj.get("state")
    if isinstance(epoch, bool) or not isinstance(epoch, int) or not 0 <= epoch < 2**53 or state not in LEASE_STATES:
        return None
    who = {k: obj.get(k) or "" for k in ("operator", "group")}
    if not all(isinstance(v, str) and len(v) <= 64 for v in who.values()):
        return None
    return {"state": state, "epoch": epoch, **who}


class RecorderService:
    """Listens on ``record/cmd`` ({"start": true} / {"stop": true}); publishes ``record/status``;
    answers ``record/files`` (:class:`~backend.recording.files.RecordFiles`).

    It follows ``access/lease``: each recording's metadata holds the operator, group and epoch of
    the lease in force at its start, and a recording ends when the rig is granted to someone else.
    With ``leases``, a command must carry the current lease's ``epoch`` (an operator's console),
    and with ``lease_secret`` (the lab file's) that lease's ``lease`` key too
    (:func:`backend.bus.commands.lease_key`); any other is refused with ``record/status``
    ``error`` ``{"code": "no_lease", ...}``.

    Commands are carried out by one thread in the order they came (a bus callback only queues
    them): Record, Stop, Record, Stop, however close together, make two files, and a Record that
    comes while a Stop still finalises its file starts the next one after it. More than
    :data:`COMMAND_DEPTH` waiting are refused with ``busy``.
    """

    def __init__(self, session: zenoh.Session, rig: str, out_dir: Path,
                 derive: Callable[[], Derive] | None = None, leases: bool = False,
                 lease_secret: str | None = None) -> None:
        self.session, self.rig, self.out_dir, self.leases = session, rig, Path(out_dir), leases
        self.lease_secret = lease_secret
        self._derive = derive or (lambda: None)      # a new derivation for each session
        self.recorder: McapRecorder | None = None
        self.last_messages = 0
        self.lease: dict[str, Any] | None = None     # the latest lease heard
        self.error: dict[str, Any] = {}
        self._session_lease: dict[str, Any] = {}     # the lease the recording started under
        self._started = 0.0
        self._faults: set[str] = set()
        self._lock = threading.Lock()
        k = keys.RigKeys(rig)
        self._status = session.declare_publisher(k.record_status, encoding=encoding("json", "RecorderStatus"))
        self._subs = [session.declare_subscriber(k.record_cmd, self._on_cmd),
                      session.declare_subscriber(k.access_lease, self._on_lease),
                      session.declare_subscriber(k.status, self._on_rig_status)]
        self.files = RecordFiles(session, rig, self.out_dir, self.current)
        self._stop = threading.Event()
        self._commands: queue.Queue = queue.Queue(maxsize=COMMAND_DEPTH)
        self.commands_done = 0                       # commands carried out (or failed) so far
        self._worker = threading.Thread(target=self._run_commands, name="helilab-record-cmd", daemon=True)
        self._worker.start()
        self._thread = threading.Thread(target=self._status_loop, daemon=True)
        self._thread.start()

    # --- the bus ------------------------------------------------------------------------
    def _on_cmd(self, sample: zenoh.Sample) -> None:
        try:
            obj = from_json(sample.payload.to_bytes(), "record")
        except MessageError as exc:
            self._refuse("malformed", str(exc))
            return
        if not (obj.get("start") is True or obj.get("stop") is True):
            self._refuse("malformed", "record: send {\"start\": true} or {\"stop\": true}")
            return
        if self.leases:
            lease, epoch = self.lease, obj.get("epoch")
            if lease is None or lease["state"] != "leased" or epoch != lease["epoch"] or isinstance(epoch, bool):
                held = f"lease {lease['epoch']} ({lease['state']})" if lease else "no lease yet"
                self._refuse("no_lease", f"record: only the holder of the rig's lease may start or stop a "
                                         f"recording; the command carries epoch {str(epoch)[:20]}, the rig has {held}")
                return
            key = obj.get("lease")
            if self.lease_secret is not None and not (isinstance(key, str) and key.isascii() and hmac.compare_digest(
                    key, lease_key(self.lease_secret, self.rig, epoch))):
                self._refuse("no_lease", f"record: only the holder of the rig's lease may start or stop a recording; "
                                         f"the command carries no key of lease {epoch}")
                return
        self._queue("start" if obj.get("start") is True else "stop")

    def _queue(self, what: str, lease: dict[str, Any] | None = None) -> None:
        """Hand a command to the command thread (never blocks a bus callback)."""
        try:
            self._commands.put_nowait((what, lease))
        except queue.Full:
            self._refuse("busy", f"record: {COMMAND_DEPTH} commands wait already; {what} refused")

    def _run_commands(self) -> None:
        """Start, stop and the lease's stop, one at a time in the order they came."""
        while True:
            what, lease = self._commands.get()
            if what == "close":
                return
            try:
                if what == "start":
                    self.start()
                elif what == "stop":
                    self.stop()
                elif self._session_lease.get("epoch") != lease["epoch"]:   # the rig went to someone else
                    self.stop()
            except Exception:         # a failed start (a full disk) must not end the commands
                log.exception("record %s failed", what)
                self.error = {"code": "internal", "message": f"record: {what} failed (see the recorder's log)",
                              "t": time.time()}
            self.commands_done += 1

    def _refuse(self, code: str, message: str) -> None:
        log.warning("record command refused: %s", message)
        self.error = {"code": code, "message": message[:300], "t": time.time()}
        self._status.put(to_json(self.status()))

    def _on_lease(self, sample: zenoh.Sample) -> None:
        lease = parse_lease(sample.payload.to_bytes())
        if lease is None:
            return
        self.lease = lease
        began = self._session_lease
        if (self.recorder is not None and lease["state"] == "leased" and began.get("state") == "leased"
                and lease["epoch"] != began.get("epoch")):
            log.info("the rig went to %s: recording of %s's lease ends", lease["operator"], began.get("operator"))
            self._queue("lease", lease)

    def _on_rig_status(self, sample: zenoh.Sample) -> None:
        if self.recorder is None:
            return
        try:
            faults = json.loads(sample.payload.to_bytes()[:65536]).get("faults", [])
        except (ValueError, AttributeError):
            return
        if isinstance(faults, list):                 # anything else is no list of fault names
            for name in (str(f)[:40] for f in faults[:32]):
                if len(self._faults) < MAX_FAULTS:   # a session's names, bounded whatever the status says
                    self._faults.add(name)

    # --- recording ----------------------------------------------------------------------
    def start(self) -> Path:
        with self._lock:
            if self.recorder is None:
                lease = dict(self.lease or {})
                meta = rig_metadata(self.session, self.rig, lease)
                path, fh = create_session_file(self.out_dir, self.rig)
                self._session_lease, self._started, self._faults = lease, time.time(), set()
                self.error = {}
                self.recorder = record_session(self.session, self.rig, path, meta, fh, self._derive())
            return self.recorder.path

    def stop(self) -> Path | None:
        with self._lock:
            rec = self.recorder
            if rec is None:
                return None
            end = {"duration_s": repr(round(time.time() - self._started, 3)),
                   "faults": json.dumps(sorted(self._faults)), "messages": str(rec.messages),
                   "dropped": str(rec.dropped)}
            rec.close(end)                   # listed as being recorded until it is finalised
            self.last_messages = rec.messages
            self.recorder = None
        return rec.path

    def current(self) -> dict[str, Any] | None:
        """The listing entry of the file being written (see :mod:`backend.bus.record_files`), or None."""
        rec = self.recorder
        if rec is None:
            return None
        lease = self._session_lease
        size = rec.path.stat().st_size if rec.path.exists() else 0
        return {"name": rec.path.name, "size": size, "start": self._started,
                "duration_s": round(time.time() - self._started, 3), "operator": lease.get("operator", ""),
                "group": lease.get("group", ""), "epoch": lease.get("epoch", -1), "faults": sorted(self._faults),
                "recording": True}

    def status(self) -> dict[str, Any]:
        rec = self.recorder
        sessions = sorted(p.name for p in self.out_dir.glob(f"{self.rig}-*.mcap")) if self.out_dir.exists() else []
        out = {"recording": rec is not None, "file": rec.path.name if rec else "",
               "messages": rec.messages if rec else self.last_messages, "sessions": sessions[-20:]}
        if self.error:
            out["error"] = self.error
        return out

    def _status_loop(self) -> None:
        while not self._stop.wait(0.5):
            self._status.put(to_json(self.status()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._commands.put(("close", None))      # after what waits: a queued Stop still finalises
        self._worker.join(10.0)
        for sub in self._subs:
            sub.undeclare()
        self.files.close()
