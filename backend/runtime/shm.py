"""The shared memory between the loop process and its service: two rings and a few words.

The loop process holds no bus connection (ros2_control's realtime buffers are the model): the
service subscribes to the commands, checks them and writes them into the *command ring*; the
loop writes telemetry, status, health and events into the *out ring*, which the service drains
onto the bus. Each ring has one writer and one reader and no lock: the writer publishes a record
by advancing the ring's tail after writing it (a writer that dies mid-write exposes nothing), the
reader frees it by advancing the head. A full ring drops the record and counts it; it never
blocks the writer. A record's header carries its sequence number, and a record whose number is
not the expected one (a header not yet visible to the reader) is left for the next read.

Layout of the block (little-endian, offsets in bytes)::

    0   magic, layout version           8   the service's pid
    16  kill count (service writes: a change is a kill; no flood can delay it)
    24  lease epoch in force (service writes; -1 before any lease was heard)
    64  the command ring (service -> loop)        then the out ring (loop -> service)

Each ring: head, tail, dropped, records written, records read (8-byte words), 24 bytes spare,
then its data.

The block is a file in ``/dev/shm`` (else the temporary directory), named after the rig and
the service's pid. The service creates it and unlinks it once the loop has mapped it, so a crash
later leaves nothing behind; :func:`remove_stale` clears one left by a run that crashed before.
"""

from __future__ import annotations

import logging
import mmap
import os
import re
import struct
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

MAGIC = 0x6865_6C69_6C61_6201          # "helilab" and the layout's version
HEADER = 64
RING_HEADER = 64
COMMAND_RING_BYTES = 64 * 1024
OUT_RING_BYTES = 1024 * 1024           # about two seconds of telemetry if nobody drains it
WRAP = 0xFFFF_FFFF                     # a record's length: the rest of the ring is empty, go to 0
_W = struct.Struct("<Q")
_I = struct.Struct("<q")
_REC = struct.Struct("<IHH")           # length, kind, sequence (low 16 bits)
KILL_AT, EPOCH_AT = 16, 24


class ShmError(RuntimeError):
    """A block that is not the loop's, is still in use, or cannot be made."""


def _align(n: int) -> int:
    return (n + 7) & ~7


class Ring:
    """One single-writer, single-reader ring of ``(kind, payload)`` records in ``buf`` at ``offset``."""

    def __init__(self, buf: memoryview, offset: int, size: int) -> None:
        self.buf, self.hdr, self.data, self.cap = buf, offset, offset + RING_HEADER, size - RING_HEADER
        self._head = self._word(0)          # the reader's position (only the reader writes it)
        self._tail = self._word(8)          # the writer's (only the writer writes it)
        self._n_in = self._word(24)         # records written (the writer's sequence)
        self._n_out = self._word(32)        # records read (the reader's)
        self.corrupt = 0                    # records the reader could not make sense of
        self._resync = False

    def _word(self, at: int) -> int:
        return _W.unpack_from(self.buf, self.hdr + at)[0]

    def _set(self, at: int, value: int) -> None:
        _W.pack_into(self.buf, self.hdr + at, value)

    @property
    def dropped(self) -> int:
        """Records the writer dropped because the ring was full, since the block was made."""
        return self._word(16)

    def put(self, kind: int, payload: bytes) -> bool:
        """Append one record (the writer's side); False, counted, if it does not fit."""
        n = len(payload)
        rec = _align(_REC.size + n)
        pos = self._tail % self.cap
        to_end = self.cap - pos
        need = rec if rec <= to_end else to_end + rec
        if rec > self.cap // 2 or self._tail + need - self._word(0) > self.cap:
            self._set(16, self.dropped + 1)
            return False
        if rec > to_end:                    # the record goes to the start: mark the rest empty
            _REC.pack_into(self.buf, self.data + pos, WRAP, 0, 0)
            self._tail += to_end
            pos = 0
        at = self.data + pos
        self.buf[at + _REC.size:at + _REC.size + n] = payload
        _REC.pack_into(self.buf, at, n, kind, self._n_in & 0xFFFF)
        self._n_in += 1
        self._tail += rec
        self._set(24, self._n_in)
        self._set(8, self._tail)            # published: the reader may take it from now on
        return True

    def take(self, limit: int) -> list[tuple[int, bytes]]:
        """Up to ``limit`` records, oldest first (the reader's side)."""
        out: list[tuple[int, bytes]] = []
        tail, head = self._word(8), self._head
        while head < tail and len(out) < limit:
            pos = head % self.cap
            n, kind, seq = _REC.unpack_from(self.buf, self.data + pos)
            if n == WRAP:
                head += self.cap - pos
                continue
            if n > self.cap - pos - _REC.size:          # nonsense: skip everything written so far
                self.corrupt += 1
                self._resync = True                     # and take the next record's number as it is
                head = tail
                break
            if self._resync:
                self._n_out, self._resync = seq, False
            elif seq != self._n_out & 0xFFFF:           # its header is not visible yet: next time
                break
            at = self.data + pos + _REC.size
            out.append((kind, bytes(self.buf[at:at + n])))
            self._n_out += 1
            head += _align(_REC.size + n)
        self._head = head
        self._set(32, self._n_out)
        self._set(0, head)
        return out

    def pending(self) -> int:
        """Bytes written and not yet read."""
        return self._word(8) - self._word(0)


def shm_dir() -> Path:
    d = Path("/dev/shm")
    return d if d.is_dir() and os.access(d, os.W_OK) else Path(tempfile.gettempdir())


def block_path(rig: str, pid: int | None = None) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", rig)[:80]
    return shm_dir() / f"helilab-{safe}-{pid if pid is not None else os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(rig: str) -> list[Path]:
    """Remove the blocks of ``rig`` left by services that are gone; the ones removed."""
    removed = []
    for path in shm_dir().glob(f"{block_path(rig, 0).name[:-1]}*"):
        pid = path.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _alive(int(pid)):
            try:
                path.unlink()
            except OSError:
                continue
            log.warning("removed %s, a shared-memory block left by a run that crashed (pid %s)", path.name, pid)
            removed.append(path)
    return removed


class Block:
    """The mapped block: its words and its two rings."""

    SIZE = HEADER + COMMAND_RING_BYTES + OUT_RING_BYTES

    def __init__(self, mm: mmap.mmap | bytearray, path: Path | None = None) -> None:
        self._mm = mm
        self.path = path
        self.buf = memoryview(mm)
        self.commands = Ring(self.buf, HEADER, COMMAND_RING_BYTES)
        self.out = Ring(self.buf, HEADER + COMMAND_RING_BYTES, OUT_RING_BYTES)

    @classmethod
    def in_memory(cls) -> "Block":
        """A block in this process's memory (both ends in one process: the tests' loop)."""
        buf = bytearray(cls.SIZE)
        _W.pack_into(buf, 0, MAGIC)
        _W.pack_into(buf, 8, os.getpid())
        _I.pack_into(buf, EPOCH_AT, -1)
        return cls(buf)

    @classmethod
    def create(cls, rig: str) -> "Block":
        """The service's block for ``rig``: a new file, after clearing blocks left by crashed runs."""
        remove_stale(rig)
        path = block_path(rig)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            raise ShmError(f"{path} exists and belongs to this process: a second backend for rig "
                           f"{rig!r} in one process") from None
        try:
            os.ftruncate(fd, cls.SIZE)
            mm = mmap.mmap(fd, cls.SIZE)
        finally:
            os.close(fd)
        _W.pack_into(mm, 8, os.getpid())
        _I.pack_into(mm, EPOCH_AT, -1)
        _W.pack_into(mm, 0, MAGIC)
        return cls(mm, path)

    @classmethod
    def attach(cls, path: str) -> "Block":
        """The loop's view of the service's block at ``path``."""
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError as exc:
            raise ShmError(f"the loop cannot open its shared memory {path}: {exc}") from None
        try:
            if os.fstat(fd).st_size != cls.SIZE:
                raise ShmError(f"{path} is not a helilab loop block of this version")
            mm = mmap.mmap(fd, cls.SIZE)
        finally:
            os.close(fd)
        if _W.unpack_from(mm, 0)[0] != MAGIC:
            mm.close()
            raise ShmError(f"{path} is not a helilab loop block of this version")
        return cls(mm, Path(path))

    def unlink(self) -> None:
        """Remove the file (both ends keep their mapping)."""
        if self.path is not None:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    # --- the words ---------------------------------------------------------------------------
    @property
    def kills(self) -> int:
        return _W.unpack_from(self.buf, KILL_AT)[0]

    def kill(self) -> None:
        """The service's side of a kill: the loop sees the count change at its next tick."""
        _W.pack_into(self.buf, KILL_AT, self.kills + 1)

    @property
    def epoch(self) -> int:
        return _I.unpack_from(self.buf, EPOCH_AT)[0]

    @epoch.setter
    def epoch(self, value: int) -> None:
        _I.pack_into(self.buf, EPOCH_AT, int(value))
