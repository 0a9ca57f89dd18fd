"""A recording's telemetry as arrays at the loop rate: what identification reads, checked.

The file is read with the damage-tolerant reader (:func:`backend.recording.reader.scan`); each
telemetry message is decoded by the message's own table (:func:`unpack_telemetry`), and one that
does not decode is counted and skipped. Ticks are ordered by their index ``seq`` (a repeated
index keeps its first tick); a gap is a tick the loop skipped, which ends a segment.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.bus.messages import MessageError
from backend.bus.telemetry import unpack_telemetry
from backend.recording.reader import ScanReport, scan

log = logging.getLogger(__name__)
Array = NDArray[np.float64]
MAX_TICKS = 2_000_000            # about 67 min at 500 Hz: longer flights are cut with --from / --to
MIN_TICKS = 100
DT_RANGE = (1e-4, 0.1)           # s, the loop periods a recording may hold


class IdentifyError(ValueError):
    """A recording identification cannot use, and why."""

    user_facing = True   # the command prints it and exits 2


@dataclass(frozen=True)
class Flight:
    """Telemetry by tick: ``t`` (n,) [s] loop time, ``seq`` (n,) tick index, ``y`` (n, 3) [rad]
    measured p, e, lam, ``u`` (n, 2) [V] Vf, Vb as written, ``armed`` (n,), ``dt`` [s], ``rig`` name."""

    t: Array
    seq: NDArray[np.int64]
    y: Array
    u: Array
    armed: NDArray[np.bool_]
    dt: float
    rig: str
    skipped: int = 0        # telemetry messages that did not decode

    @property
    def duration(self) -> float:
        return float(len(self.t) * self.dt)


def read_flight(path: str | Path, t_from: float | None = None, t_to: float | None = None) -> Flight:
    """The telemetry of ``path`` within loop times [t_from, t_to] [s from the first tick].

    Raises :class:`IdentifyError` (or the reader's ``RecordingError``) for a file without
    telemetry, with too few ticks, with more than :data:`MAX_TICKS`, or with no sensible period.
    """
    path = Path(path)
    report = ScanReport()
    topic: str | None = None
    rows: list[tuple] = []
    skipped = 0
    t0: float | None = None
    for r in scan(path, report):
        if not r.topic.endswith("/telemetry"):
            continue
        if topic is None:
            topic = r.topic
        elif r.topic != topic:
            continue                 # one rig's telemetry: the first one met
        try:
            tm = unpack_telemetry(r.data)
        except MessageError:
            skipped += 1
            continue
        t0 = tm.t if t0 is None else t0
        rel = tm.t - t0
        if (t_from is not None and rel < t_from) or (t_to is not None and rel > t_to):
            continue
        if len(rows) >= MAX_TICKS:
            raise IdentifyError(f"{path}: more than {MAX_TICKS} ticks of telemetry; "
                                "pick a part of it with --from and --to (seconds)")
        rows.append((tm.t, tm.seq, *tm.y, *tm.u, tm.armed))
    if topic is None:
        raise IdentifyError(f"{path}: no telemetry in this recording"
                            + (f" ({report.problems()})" if report.problems() else ""))
    if len(rows) < MIN_TICKS:
        raise IdentifyError(f"{path}: too short: {len(rows)} ticks of telemetry, identification needs "
                            "a flight of at least 20 s")
    if skipped:
        log.warning("%s: %d telemetry messages did not decode and were skipped", path, skipped)
    data = np.array(rows, dtype=float)
    seq = data[:, 1].astype(np.int64)
    order = np.argsort(seq, kind="stable")
    data, seq = data[order], seq[order]
    keep = np.concatenate([[True], np.diff(seq) > 0])
    data, seq = data[keep], seq[keep]
    t = data[:, 0]
    dseq = np.diff(seq)
    periods = np.diff(t)[dseq > 0] / dseq[dseq > 0]
    dt = float(np.median(periods)) if len(periods) else float("nan")
    if not (np.isfinite(dt) and DT_RANGE[0] <= dt <= DT_RANGE[1]):
        raise IdentifyError(f"{path}: the telemetry's loop period {dt!r} s is outside "
                            f"{DT_RANGE[0]}..{DT_RANGE[1]} s")
    rig = topic.split("/")[1] if topic.count("/") >= 2 else ""
    return Flight(t=t, seq=seq, y=data[:, 2:5], u=data[:, 5:7], armed=data[:, 7] > 0.5, dt=dt, rig=rig,
                  skipped=skipped)

