"""The recorder's side of ``record/files``: its recordings listed, and fetched in bounded chunks.

The wire is :mod:`backend.bus.record_files`'s. Bus callbacks only queue the query (a full
queue is refused at once); one worker thread answers, so reading files and their summaries
never runs on the bus's threads or the writer's. CSV and MAT downloads are made by a child
process at low priority (:mod:`backend.recording.download`) and cached in ``<out>/.exports``
under the recording's name and size; until one is ready a fetch is answered ``pending``.

Only files in the recorder's own folder whose names are the recorder's own pattern are ever
opened (no folders, no links, no ``..``); the file being written is listed, not served.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from backend.bus.messages import to_json
from backend.bus.record_files import (CHUNK_BYTES, RecordFilesError, check_format, check_recording_name,
                                      files_key)
from backend.bus.replies import Raw, reply_error, respond
from backend.recording.download import SUFFIX

log = logging.getLogger(__name__)
QUEUE_DEPTH = 32
EXPORT_NICE = 10
END_METADATA = "helilab.end"      # written as a recording is finalised: duration_s, faults, messages


def info_of(path: Path) -> dict[str, Any]:
    """A listing entry for a finished recording (its metadata; a file without them is scanned once)."""
    from backend.recording.reader import scan, ScanReport

    meta: dict[str, dict[str, str]] = {}
    first = last = None
    faults: set[str] = set()
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None:
                meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                st = summary.statistics
                if st is not None and st.message_count:
                    first, last = st.message_start_time, st.message_end_time
    except Exception:          # no summary, a damaged file: the scan below copes
        meta = {}
    end = meta.get(END_METADATA)
    if end is None:            # unfinalised (a crash) or older: read it through once
        report = ScanReport()
        for r in scan(path, report):
            first = r.log_time if first is None else min(first, r.log_time)
            last = r.log_time if last is None else max(last, r.log_time)
            if r.topic.endswith("/status") and r.message_encoding == "json":
                try:
                    names = json.loads(r.data).get("faults", [])
                except (ValueError, AttributeError):
                    continue
                if isinstance(names, list):
                    faults.update(str(f)[:40] for f in names[:32])
        meta = report.metadata or meta
    head = meta.get("helilab", {})
    out = {"name": path.name, "size": path.stat().st_size, "start": _float(head.get("start_epoch_s")),
           "duration_s": round((last - first) / 1e9, 3) if first is not None and last is not None else 0.0,
           "operator": head.get("operator", "")[:64], "group": head.get("group", "")[:64],
           "epoch": _int(head.get("lease_epoch"), -1), "faults": sorted(faults), "recording": False}
    if end is not None:
        out["duration_s"] = _float(end.get("duration_s"))
        try:
            out["faults"] = sorted(str(f)[:40] for f in json.loads(end.get("faults", "[]"))[:64])
        except (ValueError, TypeError):
            pass
    if not out["start"] and first is not None:
        out["start"] = first / 1e9
    return out


def _float(v: object) -> float:
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return 0.0
    return f if f == f and abs(f) < 1e12 else 0.0


def _int(v: object, default: int) -> int:
    try:
        return int(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return default


class RecordFiles:
    """Answers ``record/files`` for ``rig`` from ``out_dir``; ``current()`` is the file being written
    (its listing entry) or None."""

    def __init__(self, session: zenoh.Session, rig: str, out_dir: Path,
                 current: Callable[[], dict[str, Any] | None] = lambda: None) -> None:
        self.rig, self.out_dir, self.current = rig, Path(out_dir), current
        self.cache_dir = self.out_dir / ".exports"
        self._key = files_key(rig)
        self._infos: dict[tuple[str, int, int], dict[str, Any]] = {}
        self._jobs: dict[Path, subprocess.Popen] = {}
        self._failed: dict[Path, str] = {}
        self._q: queue.Queue = queue.Queue(QUEUE_DEPTH)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="helilab-record-files", daemon=True)
        self._thread.start()
        self._queryable = session.declare_queryable(self._key, self._on_query)

    # --- the bus ------------------------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._q.put_nowait(query)
        except queue.Full:
            reply_error(query, RecordFilesError("busy", "the recorder has too many requests waiting; ask again"))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._q.get(timeout=0.5)
            except queue.Empty:
                continue
            if query is None:
                return
            try:
                respond(query, self.answer, "record/files", key=self._key)
            finally:
                query.drop()

    def answer(self, body: dict[str, Any]) -> dict[str, Any] | Raw:
        """The answer to one decoded request: the listing, or a chunk of a file (raises :class:`RecordFilesError`)."""
        if "list" in body:
            return {"files": self.listing()}
        if "fetch" not in body:
            raise RecordFilesError("malformed", "ask {\"list\": {}} or {\"fetch\": name, \"format\": f, \"offset\": n}")
        name = check_recording_name(body["fetch"], self.rig)
        fmt = check_format(body.get("format", "mcap"))
        offset = body.get("offset", 0)
        if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0:
            raise RecordFilesError("malformed", "'offset' must be a non-negative integer")
        path = self._own_file(name)
        target = path if fmt == "mcap" else self._export(path, fmt)
        if target is None:
            return Raw(b"", to_json({"pending": True}))
        total = target.stat().st_size
        if offset > total:
            raise RecordFilesError("malformed", f"'offset' {offset} is beyond the file's {total} bytes")
        with open(target, "rb") as fh:
            fh.seek(offset)
            data = fh.read(CHUNK_BYTES)
        return Raw(data, to_json({"name": name, "format": fmt, "offset": offset, "next": offset + len(data),
                                  "total": total}))

    # --- files --------------------------------------------------------------------------
    def _own_file(self, name: str) -> Path:
        """The recording ``name`` in the recorder's folder: a regular file, not a link, not being written."""
        path = self.out_dir / name
        cur = self.current()
        if cur is not None and cur.get("name") == name:
            raise RecordFilesError("busy", f"{name} is still being recorded: stop the recording first")
        if path.is_symlink() or not path.is_file() or path.resolve().parent != self.out_dir.resolve():
            raise RecordFilesError("name", f"{name} is not one of this recorder's recordings")
        return path

    def listing(self) -> list[dict[str, Any]]:
        cur = self.current()
        out = []
        names = sorted(p.name for p in self.out_dir.glob(f"{self.rig}-*.mcap")) if self.out_dir.is_dir() else []
        for name in names:
            try:
                check_recording_name(name, self.rig)
                path = self._own_file(name)
            except RecordFilesError:
                continue
            st = path.stat()
            k = (name, st.st_size, st.st_mtime_ns)
            if k not in self._infos:
                try:
                    self._infos[k] = info_of(path)
                except (OSError, ValueError) as exc:     # not a recording after all
                    log.warning("%s left out of the listing: %s", name, exc)
                    continue
            out.append(self._infos[k])
        if cur is not None:
            out.append(cur)
        return out

    def _export(self, path: Path, fmt: str) -> Path | None:
        """The cached download of ``path`` as ``fmt``; None while a child process makes it."""
        target = self.cache_dir / f"{path.stem}-{path.stat().st_size}{SUFFIX[fmt]}"
        self._reap()
        job = self._jobs.get(target)
        if target.is_file():
            return target
        if target in self._failed:
            raise RecordFilesError("export", f"{path.name} could not be exported as {fmt}: {self._failed[target]}")
        if job is not None or any(j.poll() is None for j in self._jobs.values()):
            return None                              # being made, or one export at a time: the others wait
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, "-m", "backend.recording.download", str(path), fmt, str(target)]
        with open(self._errlog(target), "wb") as err_fh:
            self._jobs[target] = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err_fh,
                                                  preexec_fn=lambda: os.nice(EXPORT_NICE))
        log.info("exporting %s as %s", path.name, fmt)
        return None

    def _reap(self) -> None:
        """Forget finished exports; a failed one is remembered with its error."""
        for target, job in list(self._jobs.items()):
            if job.poll() is None:
                continue
            del self._jobs[target]
            errlog = self._errlog(target)
            err = errlog.read_bytes()[-300:].decode(errors="replace").strip() if errlog.is_file() else ""
            errlog.unlink(missing_ok=True)
            if job.returncode != 0 or not target.is_file():
                self._failed[target] = err or f"exit code {job.returncode}"

    @staticmethod
    def _errlog(target: Path) -> Path:
        return target.with_name(target.name + ".log")

    def close(self) -> None:
        self._queryable.undeclare()
        self._stop.set()
        try:
            self._q.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(2.0)
        for job in self._jobs.values():
            if job.poll() is None:
                job.kill()
                job.wait()
        while True:                        # queries nobody will answer now: let them go
            try:
                q = self._q.get_nowait()
            except queue.Empty:
                break
            if q is not None:
                q.drop()
