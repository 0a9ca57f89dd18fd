"""The recorder's files over the bus: list the recordings of a rig and download one, in chunks.

The recorder service answers the queryable ``helilab/<rig>/record/files`` (its identity is the
only one allowed to; the console's may ask). Queries are JSON:

=========================================================  ============================================
query                                                      reply
=========================================================  ============================================
``{"list": {}}``                                           JSON ``{"files": [info, ...]}``, oldest first
``{"fetch": NAME, "format": "mcap"|"csv"|"mat",            the bytes ``[offset, next)`` of the file as
"offset": N}``                                             the payload, at most :data:`CHUNK_BYTES`;
                                                           the attachment is JSON ``{"name", "format",
                                                           "offset", "next", "total"}``, or
                                                           ``{"pending": true}`` (empty payload) while
                                                           the export is being made: ask again
=========================================================  ============================================

Each ``info`` has ``name``, ``size`` [bytes], ``start`` [s since the epoch], ``duration_s`` [s],
``operator``, ``group``, ``epoch`` (the lease the recording was started under; -1 without
leases), ``faults`` (the fault names the rig reported during the recording) and ``recording``
(true for the file being written, which cannot be fetched yet).

Formats: ``mcap`` is the recording itself; ``csv`` is **a zip archive** holding one CSV per
channel (``telemetry.csv``, ``status.csv``, ...: the files ``helilab export --format csv``
writes); ``mat`` one MATLAB file with a struct per channel. Errors come back as the bus's one
error reply (:mod:`backend.bus.replies`) ``{"ok": false, "error": {"code", "field", "message"}}``
with the codes ``malformed``, ``name`` (not one of this recorder's recordings), ``format``,
``busy`` (still being recorded), ``export`` (the export failed). This module is the console's
side (it may import only the bus); the recorder's is :mod:`backend.recording.files`.
"""

from __future__ import annotations

import json
import math
import re
import time
from typing import Any

import zenoh

from backend.bus.keys import RigKeys, check_rig
from backend.bus.replies import LabError, NoAnswer, ask_sample

FORMATS = ("mcap", "csv", "mat")
CHUNK_BYTES = 1 << 20              # at most this much file in one reply
MAX_FILE_BYTES = 512 * 2**20       # what fetch_file accepts by default
MAX_LIST_BYTES = 4 * 2**20         # a listing reply larger than this is refused
MAX_HEADER_BYTES = 4096
MAX_FILES = 10_000
MAX_NAME = 120
PENDING_POLL_S = 0.25
# the recorder's own names: <rig>-YYYYmmdd-HHMMSS-mmm[-n].mcap (backend.recording.writer.session_file)
_STAMP = r"-\d{8}-\d{6}-\d{3}(?:-\d{1,4})?\.mcap"
INFO_FIELDS: dict[str, tuple[type, ...]] = {
    "name": (str,), "size": (int,), "start": (int, float), "duration_s": (int, float), "operator": (str,),
    "group": (str,), "epoch": (int,), "faults": (list,), "recording": (bool,),
}


class RecordFilesError(LabError, ValueError):
    """A refused request or a reply that is not what the wire promises; ``code`` says which."""

    code = "malformed"

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message, code=code)


def files_key(rig: str) -> str:
    """``helilab/<rig>/record/files``."""
    return RigKeys(rig).record_files


def check_recording_name(name: object, rig: str) -> str:
    """``name`` if it is a name the recorder of ``rig`` gives its files, else :class:`RecordFilesError`.

    Only the bare file name is accepted: no folder, no ``..``, nothing but the recorder's pattern.
    """
    check_rig(rig)
    if not isinstance(name, str) or len(name) > MAX_NAME or not re.fullmatch(re.escape(rig) + _STAMP, name):
        shown = repr(name[:60]) if isinstance(name, str) else type(name).__name__
        raise RecordFilesError("name", f"{shown} is not a recording of rig {rig!r} "
                                       f"(expected {rig}-YYYYmmdd-HHMMSS-mmm.mcap)")
    return name


def check_format(fmt: object) -> str:
    if fmt not in FORMATS:
        raise RecordFilesError("format", f"format must be one of {list(FORMATS)}, got {str(fmt)[:20]!r}")
    return str(fmt)


def check_info(obj: object) -> dict[str, Any]:
    """One listing entry with every field of :data:`INFO_FIELDS` of its type (numbers finite)."""
    if not isinstance(obj, dict):
        raise RecordFilesError("reply", "a listing entry is not an object")
    out: dict[str, Any] = {}
    for k, types in INFO_FIELDS.items():
        v = obj.get(k)
        if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
            raise RecordFilesError("reply", f"listing entry field {k!r} is missing or not {types[0].__name__}")
        if isinstance(v, float) and not math.isfinite(v):
            raise RecordFilesError("reply", f"listing entry field {k!r} is not finite")
        out[k] = v
    out["faults"] = [str(f)[:40] for f in out["faults"][:64]]
    return out


def _ask(session: zenoh.Session, rig: str, body: dict[str, Any], timeout: float) -> tuple[bytes, bytes | None]:
    """(payload, attachment) of the first reply; an error reply raises :class:`RecordFilesError`."""
    try:
        sample = ask_sample(session, files_key(rig), body, timeout, "the recorder")
    except NoAnswer:
        raise TimeoutError(f"no recorder answered on {files_key(rig)} within {timeout:g} s "
                           f"(is 'helilab record --service' running for rig {rig!r}?)") from None
    except LabError as exc:
        raise RecordFilesError.decoded(exc.code, f"recorder of rig {rig!r}: {exc.message[:400]}", exc.field) from None
    att = sample.attachment
    return sample.payload.to_bytes(), (att.to_bytes() if att is not None else None)


def list_files(session: zenoh.Session, rig: str, timeout: float = 5.0) -> list[dict[str, Any]]:
    """The recordings of ``rig``, oldest first: each a dict of :data:`INFO_FIELDS`.

    Raises :class:`RecordFilesError` (a ``ValueError``) for a refused query or a malformed reply,
    ``TimeoutError`` when no recorder answers within ``timeout`` [s].
    """
    data, _ = _ask(session, rig, {"list": {}}, timeout)
    if len(data) > MAX_LIST_BYTES:
        raise RecordFilesError("reply", f"listing of {len(data)} bytes exceeds {MAX_LIST_BYTES}")
    try:
        files = json.loads(data)["files"]
    except (ValueError, KeyError, TypeError):
        raise RecordFilesError("reply", "the recorder's listing is not JSON with 'files'") from None
    if not isinstance(files, list) or len(files) > MAX_FILES:
        raise RecordFilesError("reply", "the recorder's 'files' is not a list of at most "
                                        f"{MAX_FILES} entries")
    return [check_info(f) for f in files]


def _header(att: bytes | None) -> dict[str, Any]:
    if att is None or len(att) > MAX_HEADER_BYTES:
        raise RecordFilesError("reply", "a file chunk came without its header")
    try:
        head = json.loads(att)
    except ValueError:
        raise RecordFilesError("reply", "a file chunk's header is not JSON") from None
    if not isinstance(head, dict):
        raise RecordFilesError("reply", "a file chunk's header is not an object")
    if head.get("pending") is True:
        return head
    for k in ("offset", "next", "total"):
        v = head.get(k)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise RecordFilesError("reply", f"a file chunk's {k!r} is not a non-negative integer")
    return head


def fetch_file(session: zenoh.Session, rig: str, name: str, fmt: str, max_bytes: int = MAX_FILE_BYTES,
               timeout: float = 120.0) -> bytes:
    """The recording ``name`` of ``rig`` as ``fmt`` (``mcap``; ``csv``: a zip of per-channel CSVs; ``mat``).

    The file travels in chunks of at most :data:`CHUNK_BYTES`; ``timeout`` [s] bounds the whole
    download, the recorder's export included. Raises :class:`RecordFilesError` (a ``ValueError``)
    for a bad name or format (checked before anything is sent), a refusal, a file larger than
    ``max_bytes`` or a reply that breaks the wire's rules; ``TimeoutError`` past ``timeout``.
    """
    check_recording_name(name, rig)
    check_format(fmt)
    if not isinstance(max_bytes, int) or max_bytes <= 0:
        raise ValueError(f"max_bytes must be a positive integer, got {max_bytes!r}")
    deadline = time.monotonic() + timeout
    parts: list[bytes] = []
    offset, total = 0, None
    while total is None or offset < total:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"{name} as {fmt}: not downloaded within {timeout:g} s ({offset} bytes so far)")
        data, att = _ask(session, rig, {"fetch": name, "format": fmt, "offset": offset}, min(left, 30.0))
        head = _header(att)
        if head.get("pending") is True:
            time.sleep(min(PENDING_POLL_S, max(0.0, deadline - time.monotonic())))
            continue
        if total is None:
            total = head["total"]
            if total > max_bytes:
                raise RecordFilesError("too_large", f"{name} as {fmt} is {total} bytes, more than the "
                                                    f"{max_bytes} allowed")
        if (head["total"] != total or head["offset"] != offset or len(data) > CHUNK_BYTES
                or head["next"] != offset + len(data) or head["next"] > total or (not data and offset < total)):
            raise RecordFilesError("reply", f"{name}: chunk at {offset} does not follow the wire's rules "
                                            f"(offset {head['offset']}, next {head['next']}, {len(data)} bytes, "
                                            f"total {head['total']})")
        parts.append(data)
        offset = head["next"]
    return b"".join(parts)
