"""The recorder process's service: start and stop on command, status with the session list."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import zenoh

from backend.bus import keys
from backend.bus.messages import MessageError, encoding, from_json, to_json
from backend.recorder import McapRecorder, record_session, rig_metadata, session_file


class RecorderService:
    """Listens on ``record/cmd`` ({"start": true} / {"stop": true}); publishes ``record/status``."""

    def __init__(self, session: zenoh.Session, rig: str, out_dir: Path) -> None:
        self.session, self.rig, self.out_dir = session, rig, Path(out_dir)
        self.recorder: McapRecorder | None = None
        self.last_messages = 0
        self._lock = threading.Lock()
        self._status = session.declare_publisher(keys.record_status(rig), encoding=encoding("json", "RecorderStatus"))
        self._sub = session.declare_subscriber(keys.record_cmd(rig), self._on_cmd)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._status_loop, daemon=True)
        self._thread.start()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        try:
            obj = from_json(sample.payload.to_bytes(), "record")
        except MessageError:
            return
        if obj.get("start"):
            threading.Thread(target=self.start, daemon=True).start()
        elif obj.get("stop"):
            threading.Thread(target=self.stop, daemon=True).start()

    def start(self) -> Path:
        with self._lock:
            if self.recorder is None:
                path = session_file(self.out_dir, self.rig)
                self.recorder = record_session(self.session, self.rig, path, rig_metadata(self.session, self.rig))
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
