"""Recording a rig's bus to MCAP: every message, one channel per key, a schema for each.

The recorder is its own process (``helilab record``, or the recorder service ``helilab up``
starts); Zenoh callbacks only queue, a writer thread writes. What waits for the writer is bounded
(a live recorder drops beyond the bounds, an offline one waits for room):
at most :data:`KEY_BACKLOG` messages of one key and :data:`BACKLOG_BYTES` in all, so a key
flooded faster than the writer writes (a command flood) is dropped and counted, its memory stays
flat, and the other keys (telemetry) keep their room. Chunks are zstd-compressed (level
:data:`ZSTD_LEVEL`) and
closed at least every :data:`FLUSH_EVERY_S` (0.9 s) of wall clock or of log time, so a recorder killed
with SIGKILL loses at most that much. Each chunk is followed by its message indexes and the summary
holds the chunk indexes, the layout Foxglove's indexed reader (``@mcap/core``) requires. Log and
publish times are the caller's; a live session's come from :mod:`backend.recording.stamps` (one
wall-clock time base for every log time and header stamp).

A recorder may be given a *derive* function that turns each recorded message into further
messages (the 3D panel's transforms and scene), each with its own channel spec; it runs on the
writer thread, never in a bus callback.
"""

from __future__ import annotations

import datetime as _dt
import logging
import queue
import threading
import time
from pathlib import Path
from collections.abc import Callable, Iterable
from typing import Any, BinaryIO

import mcap.writer as _mcap_writer
import zstandard
from mcap.writer import CompressionType, IndexType, Writer

from backend.bus import keys
from backend.bus.schemas import ChannelSpec, channel_spec
from backend.bus.version import SOFTWARE
from plant.io.drops import DropCounter

log = logging.getLogger(__name__)

FLUSH_EVERY_S = 0.9   # < 1 s: what a SIGKILL can lose
KEY_BACKLOG = 4096    # messages of one key waiting for the writer: a flooded key is dropped beyond it
BACKLOG_BYTES = 32 * 2**20    # payload bytes waiting for the writer, all keys together
MAX_KEYS = 64         # keys with messages waiting; a key beyond them is dropped (the rig has about 20)
CHUNK_BYTES = 256 * 1024
INDEXES = IndexType.ALL   # chunk, message, attachment and metadata indexes
ZSTD_LEVEL = 14       # chunks 8 % smaller than zstd's default level 3, for about 1 % of a core (docs: Recordings)


class _ChunkCompressor:
    """Stands in for the ``zstandard`` module where ``mcap``'s writer compresses a chunk: it calls
    ``zstandard.compress(data)``, at zstd's default level, and takes no level of its own.

    One compressor per thread (a ``ZstdCompressor`` is not thread-safe); anything else is the module's.
    """

    def __init__(self, level: int) -> None:
        self.level = level
        self._local = threading.local()

    def compress(self, data: bytes) -> bytes:
        c = getattr(self._local, "c", None)
        if c is None:
            c = self._local.c = zstandard.ZstdCompressor(level=self.level)
        return c.compress(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(zstandard, name)


_mcap_writer.zstandard = _ChunkCompressor(ZSTD_LEVEL)    # every MCAP file a process importing this writes

Derived = tuple[str, ChannelSpec, bytes, int]
"""One derived message: (topic, its channel spec, payload, log time [ns since the epoch])."""
Derive = Callable[[str, bytes, int], Iterable[Derived]]
"""(key, payload, log time [ns]) of a recorded message -> the derived messages to record too."""


def session_file(out_dir: Path, rig: str, when: _dt.datetime | None = None, n: int = 0) -> Path:
    """``<out_dir>/<rig>-YYYYmmdd-HHMMSS-mmm.mcap`` (UTC, milliseconds), ``-<n>`` added for n > 0."""
    when = when or _dt.datetime.now(_dt.timezone.utc)
    stamp = f"{when.strftime('%Y%m%d-%H%M%S')}-{when.microsecond // 1000:03d}"
    return Path(out_dir) / f"{rig}-{stamp}{f'-{n}' if n else ''}.mcap"


def create_session_file(out_dir: Path, rig: str, when: _dt.datetime | None = None,
                        attempts: int = 1000) -> tuple[Path, BinaryIO]:
    """A new recording file, opened exclusively: an existing file is never opened for writing.

    Names are :func:`session_file`'s; when one exists the counter goes up.
    """
    when = when or _dt.datetime.now(_dt.timezone.utc)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    for n in range(attempts):
        path = session_file(out_dir, rig, when, n)
        try:
            return path, open(path, "xb")
        except FileExistsError:
            continue
    raise FileExistsError(f"no free recording name for {rig} at {when.isoformat()} in {out_dir}")


class McapRecorder:
    """Writes (key, payload, time) to an MCAP file; thread-safe through :meth:`put`.

    ``path`` must not exist (it is created exclusively), or ``fh`` is the file already
    created for it by :func:`create_session_file`. ``derive`` adds derived channels.
    """

    def __init__(self, path: Path, rig: str, metadata: dict[str, str], fh: BinaryIO | None = None,
                 derive: Derive | None = None, live: bool = False) -> None:
        self.path, self.rig, self.live = Path(path), rig, live
        if fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fh = open(self.path, "xb")
        self._fh = fh
        # message indexes after every chunk (16 uncompressed bytes a message): Foxglove's indexed
        # reader refuses chunk indexes that point at chunks without them
        self._w = Writer(self._fh, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD,
                         index_types=INDEXES)
        self._derive = derive
        self._chunk_start: int | None = None     # log time of the open chunk's first message [ns]
        self._w.start(profile="", library=SOFTWARE)
        self._w.add_metadata("helilab", metadata)
        self._channels: dict[str, tuple[int, Any]] = {}
        self._schemas: dict[str, int] = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._waiting: dict[str, int] = {}      # messages queued per key (bounded: see put)
        self._waiting_bytes = 0
        self._backlog = threading.Condition()
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.dropped = 0
        self.drops = DropCounter(log)
        self.subscriber: Any = None     # the bus subscription feeding it, undeclared on close
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="helilab-recorder", daemon=True)
        self._thread.start()

    def put(self, key: str, payload: bytes, log_ns: int | None = None, publish_ns: int | None = None) -> None:
        """Queue one message. ``live`` (fed from Zenoh callbacks): never blocks, and beyond the
        backlog's bounds the message is dropped and counted in :attr:`dropped`; otherwise (a
        flight written offline) it waits for room."""
        with self._backlog:
            while not self._room(key, len(payload)):
                if self.live:
                    self.dropped += 1
                    break
                self._backlog.wait(1.0)
            else:
                self._waiting[key] = self._waiting.get(key, 0) + 1
                self._waiting_bytes += len(payload)
                self._q.put((key, payload, log_ns if log_ns is not None else time.time_ns(), publish_ns))
                return
        self.drops.drop(key, "the writer is behind: the backlog of this key is full")

    def _room(self, key: str, size: int) -> bool:
        n = self._waiting.get(key)
        fits = len(self._waiting) < MAX_KEYS if n is None else n < KEY_BACKLOG
        return fits and (self._waiting_bytes + size <= BACKLOG_BYTES or not self._waiting)

    @property
    def backlog(self) -> tuple[int, int]:
        """(messages, payload bytes) waiting for the writer."""
        with self._backlog:
            return sum(self._waiting.values()), self._waiting_bytes

    def _taken(self, key: str, payload: bytes) -> None:
        with self._backlog:
            n = self._waiting.pop(key, 1) - 1
            if n > 0:
                self._waiting[key] = n
            self._waiting_bytes -= len(payload)
            self._backlog.notify_all()

    def _channel(self, key: str, spec: ChannelSpec | None = None) -> tuple[int, Any] | None:
        ch = self._channels.get(key)
        if ch is None:
            spec = spec or channel_spec(keys.suffix(key))
            if spec is None:
                return None
            sid = self._schemas.get(spec.schema_name)
            if sid is None:
                sid = self._w.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_data)
                self._schemas[spec.schema_name] = sid
            cid = self._w.register_channel(key, spec.message_encoding, sid)
            ch = self._channels[key] = (cid, spec.transform)
        return ch

    def _write(self, key: str, payload: bytes, log_ns: int, publish_ns: int | None,
               spec: ChannelSpec | None = None) -> None:
        ch = self._channel(key, spec)
        if ch is None:
            return
        cid, transform = ch
        try:
            data = transform(payload) if transform else payload
        except ValueError as exc:        # a payload the I/O codec refuses
            self.dropped += 1
            self.drops.drop(key, exc)
            return
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=log_ns, data=data,
                            publish_time=publish_ns if publish_ns is not None else log_ns, sequence=seq)
        self.messages += 1
        if self._chunk_start is None:
            self._chunk_start = log_ns
        if spec is None and self._derive is not None:
            try:
                derived = list(self._derive(key, payload, log_ns))
            except Exception as exc:     # a derivation must never stop the recording
                self.drops.drop(f"{key} (derived)", exc)
                return
            for topic, dspec, ddata, dlog in derived:
                self._write(topic, ddata, dlog, None, dspec)

    def _run(self) -> None:
        next_flush = time.monotonic() + FLUSH_EVERY_S
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = self._q.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is not None:
                self._taken(item[0], item[1])
                self._write(*item)
            # close the chunk after FLUSH_EVERY_S of wall clock (a crash loses at most this much)
            # or of log time (a backlog written faster than real time gets the same chunks)
            by_log = (item is not None and self._chunk_start is not None
                      and item[2] - self._chunk_start >= FLUSH_EVERY_S * 1e9)
            if by_log or time.monotonic() >= next_flush:
                self._w.flush()
                self._chunk_start = None
                next_flush = time.monotonic() + FLUSH_EVERY_S
            if self._stop.is_set() and self._q.empty():
                return

    def close(self, end_metadata: dict[str, str] | None = None) -> None:
        """Stop listening, write what is queued (then ``end_metadata`` as the ``helilab.end``
        metadata record), the summary and the footer. Closing a closed recorder does nothing."""
        if self._fh.closed:
            return
        if self.subscriber is not None:
            self.subscriber.undeclare()
            self.subscriber = None
        self._stop.set()
        self._q.put(None)                  # wakes the writer now rather than at its next flush
        self._thread.join()
        if end_metadata is not None:
            self._w.add_metadata("helilab.end", end_metadata)
        self._w.finish()
        self._fh.close()
