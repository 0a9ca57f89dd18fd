"""Recordings out to MATLAB and spreadsheets: decoded messages per channel, CSV or one ``.mat`` file.

Telemetry columns come from the message's field table (:data:`backend.bus.telemetry.COLUMNS`),
with its loop time ``t`` as ``t_loop`` beside the channel's own ``t`` [s from the start].
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from backend.bus.messages import MessageError
from backend.bus.telemetry import FIELDS, Telemetry, unpack_telemetry
from backend.recording.reader import Record, ScanReport, scan

LOOP_TIME = "t_loop"     # telemetry's own t, beside the channel's t from the start


def decode(r: Record) -> dict[str, Any]:
    """A message as a flat dict of numbers and strings (telemetry fields and JSON fields)."""
    if r.message_encoding == "cdr" and r.topic.endswith("/telemetry"):
        return telemetry_columns(unpack_telemetry(r.data))
    if r.message_encoding == "json":
        return _flatten(json.loads(r.data))
    raise MessageError(f"{r.topic}: cannot decode message encoding {r.message_encoding!r}")


def telemetry_columns(tm: Telemetry) -> dict[str, Any]:
    """One tick by export column: :data:`COLUMNS` in order, ``t`` renamed ``t_loop``, names as text."""
    out: dict[str, Any] = {}
    for f in FIELDS:
        v = getattr(tm, f.name)
        if f.table is not None:
            out.update(zip(f.columns(), v))
        else:
            out[LOOP_TIME if f.name == "t" else f.name] = int(v) if isinstance(v, bool) else v
    return out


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
            row = decode(r)          # channels no export can hold (the 3D panel's protobuf) leave no file
        except (MessageError, ValueError):
            continue
        per.setdefault(channel_name(r.topic), []).append((t, row))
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
