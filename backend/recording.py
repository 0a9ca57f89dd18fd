"""Reading recordings, finalised or not: indexed reads, a linear-scan fallback, repair, export.

A file a crash left without summary or footer is read by a linear scan that stops cleanly at
the truncation; a chunk whose CRC fails (a flipped bit) is skipped and reported. Memory stays
bounded: one chunk at a time, and no record longer than :data:`RECORD_LIMIT` is accepted.
"""

from __future__ import annotations

import json
import math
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

from backend.bus.messages import MessageError, unpack_telemetry

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 64 * 1024 * 1024


class RecordingError(ValueError):
    """A file that is not a readable recording, with what was wrong and where."""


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
    truncated_at: int | None = None
    bad_chunks: list[str] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def problems(self) -> str:
        out = []
        if self.truncated_at is not None:
            out.append(f"the file ends mid-record at byte {self.truncated_at} (not finalised)")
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
                report.truncated_at = pos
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


# --- decoding and export ------------------------------------------------------------------
def decode(r: Record) -> dict[str, Any]:
    """A message as a flat dict of numbers and strings (telemetry fields and JSON fields)."""
    if r.message_encoding == "cdr" and r.topic.endswith("/telemetry"):
        tm = unpack_telemetry(r.data)
        out: dict[str, Any] = {"t_loop": tm.t, "seq": tm.seq, "flags": tm.flags}
        for name, values, labels in (("y", tm.y, ("p", "e", "lam")),
                                     ("xhat", tm.xhat, ("p", "pdot", "e", "edot", "lam", "lamdot")),
                                     ("r", tm.r, ("p_c", "edot_c", "e_c", "lamdot_c", "vs_ff", "vd_ff")),
                                     ("u", tm.u, ("Vf", "Vb"))):
            for lbl, v in zip(labels, values):
                out[f"{name}_{lbl}"] = v
        out.update(mode=tm.mode, estimator=tm.estimator, armed=int(tm.armed))
        return out
    if r.message_encoding == "json":
        return _flatten(json.loads(r.data))
    raise MessageError(f"{r.topic}: cannot decode message encoding {r.message_encoding!r}")


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}{k}_"))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.update(_flatten(v, f"{prefix}{i}_"))
    else:
        out[prefix[:-1]] = obj if not isinstance(obj, bool) else int(obj)
    return out


def channel_name(topic: str) -> str:
    """A file- and MATLAB-safe name for a topic: ``helilab/rig/cmd/joystick`` -> ``cmd_joystick``."""
    return "_".join(topic.split("/")[2:]) or "root"


def collect(path: str | Path, t_from: float | None = None, t_to: float | None = None
            ) -> tuple[dict[str, list[tuple[float, dict[str, Any]]]], ScanReport]:
    """Decoded messages per channel with times [s] from the first message, within [t_from, t_to]."""
    report = ScanReport()
    per: dict[str, list[tuple[float, dict[str, Any]]]] = {}
    t0: int | None = None
    for r in scan(path, report):
        t0 = r.log_time if t0 is None else min(t0, r.log_time)
        t = (r.log_time - t0) / 1e9
        if (t_from is not None and t < t_from) or (t_to is not None and t > t_to):
            continue
        try:
            per.setdefault(channel_name(r.topic), []).append((t, decode(r)))
        except (MessageError, ValueError):
            continue
    return per, report


def export(path: str | Path, fmt: str, out: str | Path | None = None, t_from: float | None = None,
           t_to: float | None = None) -> tuple[Path, ScanReport]:
    """CSV per channel (a folder) or one MATLAB ``.mat`` file with a struct per channel."""
    import csv

    import numpy as np
    import scipy.io

    path = Path(path)
    per, report = collect(path, t_from, t_to)
    if fmt == "csv":
        folder = Path(out) if out else path.with_suffix("")
        folder.mkdir(parents=True, exist_ok=True)
        for name, rows in per.items():
            cols = sorted({k for _, d in rows for k in d})
            with open(folder / f"{name}.csv", "w", newline="") as fh:
                wr = csv.writer(fh)
                wr.writerow(["t", *cols])
                for t, d in rows:
                    wr.writerow([repr(t), *[_cell(d.get(c, "")) for c in cols]])
        return folder, report
    if fmt == "mat":
        target = Path(out) if out else path.with_suffix(".mat")
        mat: dict[str, Any] = {}
        for name, rows in per.items():
            cols = sorted({k for _, d in rows for k in d})
            st: dict[str, Any] = {"t": np.array([t for t, _ in rows])}
            for c in cols:
                vals = [d.get(c) for _, d in rows]
                if all(isinstance(v, (int, float)) for v in vals):
                    st[c] = np.array(vals, dtype=float)
                else:
                    st[c] = np.array(["" if v is None else str(v) for v in vals], dtype=object)
            mat[name] = st
        scipy.io.savemat(target, mat, long_field_names=True, do_compression=True)
        return target, report
    raise ValueError(f"unknown export format {fmt!r}: choose csv or mat")


def _cell(v: Any) -> str:
    return repr(v) if isinstance(v, float) and math.isfinite(v) else str(v)


def metadata_of(path: str | Path) -> dict[str, dict[str, str]]:
    report = ScanReport()
    for _ in scan(path, report):
        break
    if not report.metadata:       # linear scans meet metadata after the messages
        for _ in scan(path, report):
            pass
    return report.metadata

