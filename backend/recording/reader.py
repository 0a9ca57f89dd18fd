"""Reading recordings, finalised or not: indexed reads, a linear-scan fallback, repair, export.

A file a crash left without summary or footer is read by a linear scan that stops cleanly at
the truncation; a chunk whose CRC fails (a flipped bit) is skipped and reported. Memory stays
bounded: one chunk at a time, and no record longer than :data:`RECORD_LIMIT` is accepted.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.reader import breakup_chunk, make_reader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer


MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 64 * 1024 * 1024


class RecordingError(ValueError):
    """A file that is not a readable recording, with what was wrong and where."""

    user_facing = True   # the command prints it and exits 2


@dataclass(frozen=True)
class Record:
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class ScanReport:
    """What a read found: messages, metadata, and every problem met on the way."""

    messages: int = 0
    finalised: bool = True
    truncated_at: int | None = None      # where a partial record starts (the file ends inside it)
    partial_bytes: int = 0               # of that record, the bytes the file holds
    clean_end: int | None = None         # an unfinalised file that ends after a whole record: its size
    bad_chunks: list[str] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def problems(self) -> str:
        """What the read found wrong, in words ("" for a sound finalised file)."""
        out = []
        if self.truncated_at is not None:
            out.append(f"not finalised: the file ends mid-record, in a partial record of {self.partial_bytes} "
                       f"bytes at byte {self.truncated_at} (everything before it is read)")
        elif self.clean_end is not None:
            out.append(f"not finalised: the file ends on a record boundary at byte {self.clean_end} (no partial "
                       "record; the summary and footer were never written)")
        out += self.bad_chunks
        return "; ".join(out)


def check_recording(path: Path) -> None:
    """Raise :class:`RecordingError` unless ``path`` starts like an MCAP file."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head != MAGIC:
        raise RecordingError(f"{path}: not an MCAP recording (bad magic {head[:8]!r})")


def has_summary(path: Path) -> bool:
    with open(path, "rb") as fh:
        try:
            return make_reader(fh).get_summary() is not None
        except (McapError, EndOfFile, struct.error, ValueError, AssertionError):
            return False


def scan(path: str | Path, report: ScanReport | None = None) -> Iterator[Record]:
    """Every intact message in file order (indexed read when the file is finalised)."""
    path = Path(path)
    report = report if report is not None else ScanReport()
    check_recording(path)
    yielded = 0
    report.finalised = has_summary(path)
    if report.finalised:
        with open(path, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            try:
                for md in reader.iter_metadata():
                    report.metadata[md.name] = dict(md.metadata)
                for schema, ch, msg in reader.iter_messages(log_time_order=False):
                    report.messages += 1
                    yielded += 1
                    yield _record(schema, ch, msg)
                return
            except Exception as exc:  # CRC mismatch, bad compression, broken index
                report.bad_chunks.append(f"indexed read failed ({exc}); read linearly instead")
    # file order is chunk order both ways: skip what the indexed read already gave
    for i, rec in enumerate(_linear(path, report)):
        if i >= yielded:
            report.messages += 1
            yield rec


def _record(schema: Schema | None, ch: Channel, msg: Message) -> Record:
    return Record(ch.topic, schema.name if schema else "", schema.encoding if schema else "",
                  schema.data if schema else b"", ch.message_encoding, msg.log_time, msg.publish_time,
                  msg.sequence, msg.data)


def _linear(path: Path, report: ScanReport) -> Iterator[Record]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as fh:
        reader = StreamReader(fh, emit_chunks=True, record_size_limit=RECORD_LIMIT)
        it = reader.records
        while True:
            pos = fh.tell()
            try:
                rec = next(it)
            except StopIteration:
                return
            except (EndOfFile, struct.error, RecordLengthLimitExceeded, InvalidMagic, McapError, ValueError) as exc:
                size = path.stat().st_size
                if isinstance(exc, EndOfFile) and pos >= size:
                    report.clean_end = size
                else:
                    report.truncated_at, report.partial_bytes = pos, max(0, size - pos)
                if not isinstance(exc, EndOfFile):
                    report.bad_chunks.append(f"unreadable record near byte {pos}: {exc}")
                return
            inner = [rec]
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:  # CRC mismatch, bad compression: skip this chunk only
                    report.bad_chunks.append(f"chunk at {rec.message_start_time / 1e9:.3f} s skipped: {exc}")
                    continue
            for r in inner:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Metadata):
                    report.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Message) and r.channel_id in channels:
                    ch = channels[r.channel_id]
                    yield _record(schemas.get(ch.schema_id), ch, r)


def repair(path: str | Path, out: str | Path | None = None) -> tuple[Path, ScanReport]:
    """Rewrite every intact message into a finalised file (default: ``<name>.repaired.mcap``)."""
    path = Path(path)
    out = Path(out) if out is not None else path.with_suffix(".repaired.mcap")
    report = ScanReport()
    with open(out, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="helilab repair")
        schema_ids: dict[tuple, int] = {}
        channel_ids: dict[str, int] = {}
        for r in scan(path, report):
            skey = (r.schema_name, r.schema_encoding, r.schema_data)
            if skey not in schema_ids:
                schema_ids[skey] = w.register_schema(r.schema_name, r.schema_encoding, r.schema_data)
            if r.topic not in channel_ids:
                channel_ids[r.topic] = w.register_channel(r.topic, r.message_encoding, schema_ids[skey])
            w.add_message(channel_ids[r.topic], log_time=r.log_time, data=r.data,
                          publish_time=r.publish_time, sequence=r.sequence)
        for name, md in report.metadata.items():
            w.add_metadata(name, md)
        w.finish()
    return out, report


def metadata_of(path: str | Path) -> dict[str, dict[str, str]]:
    report = ScanReport()
    for _ in scan(path, report):
        break
    if not report.metadata:       # linear scans meet metadata after the messages
        for _ in scan(path, report):
            pass
    return report.metadata

