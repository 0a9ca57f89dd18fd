"""Start-up times of the lab's commands, from process start to ready; prints a table.

Run: ``python benchmarks/bench_startup.py [--runs N]`` on a quiet machine. Ready means:
``helilab ui`` serves its page, ``helilab record`` says it is writing, ``helilab backend``
publishes its first telemetry. A router (and, for the console and recorder, a backend) runs
beforehand, as in ``helilab up``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402


def _until(cond, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError("not ready in time")
        time.sleep(0.01)


def serving(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=0.5) as r:
            return r.status == 200
    except OSError:
        return False


def time_ui(ep: str) -> float:
    port = free_port()
    t0 = time.monotonic()
    ui = helilab("ui", "--connect", ep, "--port", str(port))
    try:
        _until(lambda: serving(port))
        return time.monotonic() - t0
    finally:
        stop(ui)


def time_record(ep: str, out: Path) -> float:
    t0 = time.monotonic()
    rec = helilab("record", "--connect", ep, "--out", str(out))
    lines: list[str] = []
    try:
        while True:
            line = rec.stdout.readline()
            if not line:
                raise RuntimeError("the recorder exited: " + "".join(lines))
            lines.append(line)
            if "writing" in line:
                return time.monotonic() - t0
    finally:
        stop(rec)


def time_backend(ep: str) -> float:
    c = Client(ep)
    try:
        t0 = time.monotonic()
        be = helilab("backend", "--connect", ep)
        try:
            _until(lambda: len(c.telemetry) > 0)
            return time.monotonic() - t0
        finally:
            stop(be)
    finally:
        c.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    import tempfile

    out = Path(tempfile.mkdtemp())
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = helilab("router", "--listen", ep)
    time.sleep(0.6)
    table = Table("Start-up, from process start to ready (median of runs)")
    try:
        def rows(what: str, fn, target: str):
            times = [fn() for _ in range(args.runs)]
            yield (what, f"median {statistics.median(times):.2f} s, max {max(times):.2f} s (n={len(times)})", target)

        table.measure("helilab backend", lambda: rows("helilab backend -> first telemetry",
                                                      lambda: time_backend(ep), ""))
        backend = helilab("backend", "--connect", ep)
        probe = Client(ep)
        try:
            probe.wait_alive()
            table.measure("helilab ui", lambda: rows("helilab ui -> serving its page", lambda: time_ui(ep), "<= 1.5 s"))
            table.measure("helilab record", lambda: rows("helilab record -> writing",
                                                         lambda: time_record(ep, out), "<= 1.5 s"))
        finally:
            probe.close()
            stop(backend)
    finally:
        stop(router)


if __name__ == "__main__":
    main()
