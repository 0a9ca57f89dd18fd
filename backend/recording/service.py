"""The recorder process's service: record a rig's bus, start and stop on command, status with the sessions.

The service records the bus as it is; channels derived from it (the 3D panel's transforms and
scene) come from a *derive* factory its caller passes in (``helilab record`` passes the rig's),
one fresh derivation per session, run on the writer's thread.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import threading
import time
from pathlib import Path
from collections.abc import Callable
from typing import Any, BinaryIO

import zenoh

from backend.bus import keys
from backend.bus.camera import image_time
from backend.bus.messages import MessageError, encoding, from_json, to_json
from backend.bus.telemetry import telemetry_time
from backend.bus.version import SOFTWARE
from backend.recording.writer import Derive, McapRecorder, create_session_file

log = logging.getLogger(__name__)


def record_session(session: zenoh.Session, rig: str, path: Path, metadata: dict[str, str],
                   fh: BinaryIO | None = None, derive: Derive | None = None) -> McapRecorder:
    """Start recording every key of ``rig``; returns the recorder (``close`` it to finish).

    ``fh`` is the file :func:`create_session_file` made for ``path``; ``derive``, when given,
    adds derived channels (see :class:`McapRecorder`).
    """
    rec = McapRecorder(path, rig, metadata, fh, derive)

    anchor = [0, -1]     # epoch ns of loop time 0, last tick ns

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        now = time.time_ns()
        t = telemetry_time(data) if key.endswith("/telemetry") else None
        tick = int(t * 1e9) if t is not None else None
        if tick is None:
            shown = image_time(data) if key.endswith("/camera/image") and anchor[1] >= 0 else None
            # a camera frame is logged at the time of the tick it shows, on the telemetry's clock
            rec.put(key, data, log_ns=now if shown is None else anchor[0] + int(shown * 1e9),
                    publish_ns=None if shown is None else int(shown * 1e9))
            return
        if tick < anchor[1] or anchor[1] < 0:        # first tick, or the loop restarted
            anchor[0] = now - tick
        anchor[1] = tick
        # telemetry is logged at its tick time on the wall clock: regular, so it compresses
        rec.put(key, data, log_ns=anchor[0] + tick, publish_ns=tick)

    rec.subscriber = session.declare_subscriber(keys.RigKeys(rig).all, on_sample)
    return rec


def rig_metadata(session: zenoh.Session, rig: str) -> dict[str, str]:
    """The metadata record: the rig's active configuration and design, software, start time."""
    meta = {"rig": rig, "software": SOFTWARE,
            "start_time": _dt.datetime.now(_dt.timezone.utc).isoformat(), "operator": ""}
    try:
        for reply in session.get(keys.RigKeys(rig).config, timeout=3.0):
            if reply.ok is not None:
                body = json.loads(reply.ok.payload.to_bytes())
                meta["config"] = json.dumps(body.get("config", {}))
                meta["design"] = json.dumps(body.get("design", {}))
                meta["params"] = json.dumps(body.get("design", {}).get("params", {}))
    except zenoh.ZError:
        pass
    return meta




class RecorderService:
    """Listens on ``record/cmd`` ({"start": true} / {"stop": true}); publishes ``record/status``."""

    def __init__(self, session: zenoh.Session, rig: str, out_dir: Path,
                 derive: Callable[[], Derive] | None = None) -> None:
        self.session, self.rig, self.out_dir = session, rig, Path(out_dir)
        self._derive = derive or (lambda: None)      # a new derivation for each session
        self.recorder: McapRecorder | None = None
        self.last_messages = 0
        self._lock = threading.Lock()
        self._status = session.declare_publisher(keys.RigKeys(rig).record_status, encoding=encoding("json", "RecorderStatus"))
        self._sub = session.declare_subscriber(keys.RigKeys(rig).record_cmd, self._on_cmd)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._status_loop, daemon=True)
        self._thread.start()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        try:
            obj = from_json(sample.payload.to_bytes(), "record")
        except MessageError as exc:
            log.warning("record command refused: %s", exc)
            return
        if obj.get("start"):
            threading.Thread(target=self.start, daemon=True).start()
        elif obj.get("stop"):
            threading.Thread(target=self.stop, daemon=True).start()

    def start(self) -> Path:
        with self._lock:
            if self.recorder is None:
                meta = rig_metadata(self.session, self.rig)
                path, fh = create_session_file(self.out_dir, self.rig)
                self.recorder = record_session(self.session, self.rig, path, meta, fh, self._derive())
            return self.recorder.path

    def stop(self) -> Path | None:
        with self._lock:
            rec, self.recorder = self.recorder, None
        if rec is None:
            return None
        rec.close()
        self.last_messages = rec.messages
        return rec.path

    def status(self) -> dict[str, Any]:
        rec = self.recorder
        sessions = sorted(p.name for p in self.out_dir.glob(f"{self.rig}-*.mcap")) if self.out_dir.exists() else []
        return {"recording": rec is not None, "file": rec.path.name if rec else "",
                "messages": rec.messages if rec else self.last_messages, "sessions": sessions[-20:]}

    def _status_loop(self) -> None:
        while not self._stop.wait(0.5):
            self._status.put(to_json(self.status()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sub.undeclare()
