"""``helilab replay``: a recording republished on the bus as a rig of its own.

The replay rig publishes what the live rig published (telemetry, and again in batches; status,
health, events, configuration changes) with the recorded bytes and timing, scaled by
``speed``; it answers configuration gets with the recorded configuration and refuses every
command. Control on ``replay/cmd``: ``{"pause": bool}``, ``{"seek": seconds}``,
``{"speed": 0.1..10}``; state on ``replay/status`` at 10 Hz. A camera frame goes out stamped with its loop time again, as the
camera sent it.
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from mcap.reader import make_reader

from backend.bus import keys
from backend.bus.messages import MessageError, encoding, from_json, to_json
from backend.bus.replies import LabError, serve
from backend.bus.telemetry import BATCH_ENCODING, TELEMETRY_ENCODING, Batcher
from backend.recording.reader import check_recording, has_summary, metadata_of, repair
from backend.recording.stamps import restamp_image

REPUBLISHED = ("telemetry", "status", "health", "event", "config/changed", "camera/image")
SPEED_RANGE = (0.1, 10.0)


def _on_bus(suffix: str, data: bytes, publish_ns: int) -> bytes:
    """A recorded message as the bus carries it: a camera frame stamped with the loop time it shows
    again (its publish time; the file stamps it on the wall clock, :mod:`backend.recording.stamps`)."""
    if suffix != "camera/image":
        return data
    try:
        return restamp_image(data, publish_ns)
    except MessageError:
        return data


def replay_rig_name(path: Path) -> str:
    """A rig name from the file name: ``replay-`` and the name lowercased, ``[a-z0-9_-]``, at most
    63 characters (a replay never poses as a live rig, and the lab's ACL lets it use only these)."""
    name = re.sub(r"[^a-z0-9_\-]+", "-", path.stem.lower()).strip("-")
    return keys.check_rig((keys.REPLAY_PREFIX + name)[:63].rstrip("-") if name else keys.REPLAY_PREFIX + "recording")


class Replayer:
    """Plays ``path`` onto ``session`` as rig ``rig`` (from the start, or ``paused`` there until a
    Play); :meth:`run` blocks until ``stop``."""

    def __init__(self, session: zenoh.Session, path: str | Path, rig: str | None = None, speed: float = 1.0,
                 paused: bool = False) -> None:
        path = Path(path)
        check_recording(path)
        self._repaired: Path | None = None
        if not has_summary(path):      # a crash left no index: replay a repaired copy (deleted after the run)
            fixed = Path(tempfile.mkdtemp(prefix="helilab-replay-")) / path.name
            repair(path, fixed)
            path = self._repaired = fixed
        self.path, self.session = path, session
        self.rig = rig or replay_rig_name(path)
        self._fh = open(path, "rb")
        self._reader = make_reader(self._fh)
        summary = self._reader.get_summary()
        stats = summary.statistics if summary else None
        self.t_start = stats.message_start_time if stats else 0
        self.duration = ((stats.message_end_time - stats.message_start_time) / 1e9) if stats else 0.0
        self.metadata = metadata_of(path).get("helilab", {})
        self.speed = self._check_speed(speed)
        self.paused = bool(paused)   # paused: waits at the start for a Play
        self.position = 0.0          # s into the recording
        self._seek: float | None = None
        self._lock = threading.Lock()
        self._pubs: dict[str, Any] = {}
        self._batch: Batcher | None = None
        self.published = 0

    @staticmethod
    def _check_speed(speed: Any) -> float:
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not (
                SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]):
            raise MessageError(f"replay: speed must be within {SPEED_RANGE[0]}..{SPEED_RANGE[1]}, got {speed!r}")
        return float(speed)

    def command(self, payload: bytes) -> None:
        """Apply a ``replay/cmd`` payload (raises :class:`MessageError` when malformed)."""
        obj = from_json(payload, "replay")
        with self._lock:
            if "pause" in obj:
                if not isinstance(obj["pause"], bool):
                    raise MessageError("replay: 'pause' must be true or false")
                self.paused = obj["pause"]
                if not self.paused and self.position >= self.duration and "seek" not in obj:
                    self._seek = 0.0          # Play at the end starts again
            if "speed" in obj:
                self.speed = self._check_speed(obj["speed"])
            if "seek" in obj:
                t = obj["seek"]
                if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t <= self.duration:
                    raise MessageError(f"replay: seek must be within 0..{self.duration:.3f} s, got {t!r}")
                self._seek = float(t)
            unknown = set(obj) - {"pause", "speed", "seek"}
            if unknown:
                raise MessageError(f"replay: unknown entries {sorted(unknown)}")

    def status(self) -> dict[str, Any]:
        return {"t": self.position, "duration": self.duration, "paused": self.paused, "speed": self.speed,
                "file": self.path.name}

    def _publisher(self, suffix: str, schema_name: str) -> Any:
        pub = self._pubs.get(suffix)
        if pub is None:
            enc = TELEMETRY_ENCODING if suffix == "telemetry" else (
                zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(schema_name) if suffix == "camera/image"
                else encoding("json", schema_name.rsplit("/", 1)[-1]))
            pub = self._pubs[suffix] = self.session.declare_publisher(f"{keys.ROOT}/{self.rig}/{suffix}", encoding=enc)
        return pub

    def _batcher(self) -> Batcher:
        """The replayed telemetry once more in batches, as the live rig's service puts it."""
        if self._batch is None:
            pub = self.session.declare_publisher(keys.RigKeys(self.rig).telemetry_batch, encoding=BATCH_ENCODING)
            self._pubs["telemetry/batch"] = pub
            self._batch = Batcher(pub.put)
        return self._batch

    def _on_config(self, body: dict[str, Any]) -> dict[str, Any]:
        """The ``config`` queryable: the recorded configuration and design; anything asked is refused."""
        if body:
            raise LabError("a replay rig accepts no commands", code="replay")
        config = json.loads(self.metadata.get("config", "{}"))
        design = json.loads(self.metadata.get("design", "{}"))
        return {"ok": True, "version": 0, "config": config, "design": design, "replay": self.status()}

    @staticmethod
    def _on_config_set(body: dict[str, Any]) -> dict[str, Any]:
        """The ``config/set`` queryable: a replay applies nothing, and says so."""
        raise LabError("a replay rig accepts no commands", code="replay")

    def run(self, stop: threading.Event) -> None:
        s = self.session
        status_pub = s.declare_publisher(keys.RigKeys(self.rig).replay_status, encoding=encoding("json", "ReplayStatus"))
        event_pub = self._publisher("event", "Event")

        def on_cmd(sample: zenoh.Sample) -> None:
            try:
                self.command(sample.payload.to_bytes())
            except MessageError as exc:
                event_pub.put(to_json({"event": "rejected", "command": "replay", "error": str(exc)}))

        subs = [s.declare_subscriber(keys.RigKeys(self.rig).replay_cmd, on_cmd),
                serve(s, keys.RigKeys(self.rig).config, self._on_config, "config"),
                serve(s, keys.RigKeys(self.rig).config_set, self._on_config_set, "config")]
        token = s.liveliness().declare_token(keys.RigKeys(self.rig).alive)
        status_thread = threading.Thread(target=self._status_loop, args=(status_pub, stop), daemon=True)
        status_thread.start()
        try:
            while not stop.is_set():
                self._play_from(self.position, stop)
                # at the end (or after a seek request) wait while paused at the last position
                while not stop.is_set() and self._seek is None and (self.paused or self.position >= self.duration):
                    stop.wait(0.05)
                with self._lock:
                    if self._seek is not None:
                        self.position, self._seek = self._seek, None
        finally:
            token.undeclare()
            for sub in subs:
                sub.undeclare()
            status_thread.join(1.0)
            self._fh.close()
            if self._repaired is not None:
                shutil.rmtree(self._repaired.parent, ignore_errors=True)

    def _status_loop(self, pub: Any, stop: threading.Event) -> None:
        while not stop.wait(0.1):
            pub.put(to_json(self.status()))

    def _play_from(self, position: float, stop: threading.Event) -> None:
        start_ns = self.t_start + int(position * 1e9)
        wall0, rec0, speed = time.monotonic(), position, self.speed
        for schema, channel, msg in self._reader.iter_messages(starting_at=start_ns, log_time_order=True):
            suffix = keys.suffix(channel.topic)
            if suffix not in REPUBLISHED:
                continue
            t_rec = (msg.log_time - self.t_start) / 1e9
            while True:
                if stop.is_set() or self._seek is not None:
                    return
                if self.paused:
                    self._batcher().flush()
                    stop.wait(0.02)
                    wall0, rec0, speed = time.monotonic(), self.position, self.speed
                    continue
                if self.speed != speed:
                    wall0, rec0, speed = time.monotonic(), self.position, self.speed
                wait = (t_rec - rec0) / speed - (time.monotonic() - wall0)
                if wait <= 0:
                    break
                self._batcher().due()
                stop.wait(min(wait, 0.02))
            data = _on_bus(suffix, msg.data, msg.publish_time)
            self._publisher(suffix, schema.name if schema else "").put(data)
            if suffix == "telemetry":
                self._batcher().add(data)
            self.position = t_rec
            self.published += 1
        self._batcher().flush()
        self.position = self.duration
