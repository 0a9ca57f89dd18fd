"""Console benchmarks with real headless Chromium pages against ``helilab up``; prints a table.

Loop lateness with 0 and 10 browser clients, console CPU per client, the websocket frames a
browser receives per second, and a tuning preview's round trip (design + pole map).
``--cost [ROOT ...]``: only what one 1280x800 page costs (bytes on connect, bytes per second while
the rig flies), against the lab in each ROOT (default: this checkout) in turn, twice, so a
before → after pair (``--cost OLD NEW``) is measured side by side on the same machine.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.link import RigLink  # noqa: E402
from backend.bus import keys  # noqa: E402
from app.polemap import pole_map_svg  # noqa: E402
from benchmarks.table import print_table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402
from tests.app.conftest import ARGS, CHROMIUM  # noqa: E402



def keep_flying(c: Client, done: threading.Event) -> None:
    """Arm and weave the stick at 50 Hz until ``done``, so poses and plots change every frame."""
    c.put(keys.RigKeys("default").arm, {})
    k = 0
    while not done.is_set():
        c.put(keys.RigKeys("default").joystick, {"x": 0.5 * np.sin(0.05 * k), "y": -0.3, "held": True})
        k += 1
        time.sleep(0.02)

def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ui_pid(up_pid: int) -> int:
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
                stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == up_pid and b"ui" in cmd:
                return int(d.name)
    raise RuntimeError("no ui process found")


class FrameCounter(threading.Thread):
    """A websocket client of the console counting what it is sent (every client gets the same)."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.frames = port, 0

    def run(self) -> None:
        import asyncio

        import viser
        import websockets

        async def count() -> None:
            async with websockets.connect(f"ws://127.0.0.1:{self.port}", max_size=None,
                                          subprotocols=[f"viser-v{viser.__version__}"]) as ws:
                async for _ in ws:
                    self.frames += 1

        try:
            asyncio.run(count())
        except Exception as exc:  # noqa: BLE001 - a benchmark helper reports and stops
            print(f"frame counter stopped: {exc}", file=sys.stderr)


def window(c: Client, seconds: float) -> float:
    time.sleep(5.5 + seconds)      # a fresh 5 s lateness window
    return c.health[-1]["lateness_p99_ms"]


def bytes_sent(port: int) -> int:
    """Bytes the console has sent on its open connections (``ss``'s bytes_sent, server side)."""
    import re
    import subprocess

    out = subprocess.run(["ss", "-tinH", "state", "established", f"sport = :{port}"], capture_output=True,
                         text=True, check=True).stdout
    return sum(int(m) for m in re.findall(r"bytes_sent:(\d+)", out))


def page_cost(root: Path, settle_s: float = 10.0, measure_s: float = 10.0) -> tuple[float, float]:
    """(bytes the console sends one 1280x800 page in its first ``settle_s``, bytes/s after that)."""
    import subprocess

    from playwright.sync_api import sync_playwright

    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    up = subprocess.Popen([sys.executable, "-m", "backend.cli", "up", "--port", str(port), "--listen", endpoint],
                          cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    c = Client(endpoint, telemetry=False)
    flying = threading.Event()
    fly = lambda: keep_flying(c, flying)  # noqa: E731

    try:
        c.wait_alive()
        threading.Thread(target=fly, daemon=True).start()
        wait_port(port)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            pg = browser.new_page(viewport={"width": 1280, "height": 800})
            pg.goto(f"http://127.0.0.1:{port}")
            pg.wait_for_timeout(1e3 * settle_s)
            on_connect = bytes_sent(port)        # page, scripts and the websocket so far
            pg.wait_for_timeout(1e3 * measure_s)
            rate = (bytes_sent(port) - on_connect) / measure_s
            browser.close()
        return float(on_connect), rate
    finally:
        flying.set()
        time.sleep(0.1)
        c.close()
        stop(up, timeout=20)


def wait_port(port: int, timeout: float = 60.0) -> None:
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"no console on port {port}")


def cost_rows(roots: list[Path], rounds: int = 2) -> list[tuple[str, str, str]]:
    """What one page costs for each checkout in ``roots`` (before → after), measured in turn
    ``rounds`` times so both see the same machine; each figure is the median of its rounds."""
    got: dict[Path, list[tuple[float, float]]] = {r: [] for r in roots}
    for _ in range(rounds):
        for root in roots:
            got[root].append(page_cost(root))
    conn = [float(np.median([c for c, _ in got[r]])) for r in roots]
    rate = [float(np.median([b for _, b in got[r]])) for r in roots]
    return [("one 1280x800 page, its first 10 s (page, scripts, scene, GUI)",
             " → ".join(f"{c / 1e6:.2f} MB" for c in conn), "<= 1.5 MB"),
            ("one page while the rig flies", " → ".join(f"{b / 1e3:.0f} KB/s" for b in rate), "<= 150 KB/s")]


def main() -> None:
    from playwright.sync_api import sync_playwright

    if "--cost" in sys.argv:
        rest = [Path(a) for a in sys.argv[sys.argv.index("--cost") + 1:]]
        print_table(cost_rows(rest or [Path(__file__).resolve().parent.parent]))
        return

    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    up = helilab("up", "--port", str(port), "--listen", endpoint)
    c = Client(endpoint, telemetry=False)
    rows = []
    flying = threading.Event()
    fly = lambda: keep_flying(c, flying)  # noqa: E731

    try:
        c.wait_alive()
        threading.Thread(target=fly, daemon=True).start()
        time.sleep(3)
        pid = ui_pid(up.pid)
        cpu0, t0 = cpu_seconds(pid), time.monotonic()
        p99_idle = window(c, 4.0)
        cpu_idle = (cpu_seconds(pid) - cpu0) / (time.monotonic() - t0)
        counter = FrameCounter(port)
        counter.start()
        time.sleep(2)
        f_idle0, t_idle0 = counter.frames, time.monotonic()
        time.sleep(3)
        fps_idle = (counter.frames - f_idle0) / (time.monotonic() - t_idle0)
        with sync_playwright() as p:
            # the browsers stand in for students' machines: keep them on the second core
            cpus = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {max(cpus)})
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            os.sched_setaffinity(0, cpus)
            pages = []
            for i in range(int(os.environ.get("HELILAB_BENCH_PAGES", "10"))):
                # small windows: ten software-rendered WebGL pages share this machine's two cores
                pg = browser.new_page(viewport={"width": 200, "height": 150})
                pg.goto(f"http://127.0.0.1:{port}")
                pg.get_by_text("Tuning").first.wait_for(state="attached", timeout=120000)
                pages.append(pg)
            time.sleep(3)
            f0, cpu0, t0 = counter.frames, cpu_seconds(pid), time.monotonic()
            p99_ten = window(c, 4.0)
            dt = time.monotonic() - t0
            fps = (counter.frames - f0) / dt
            cpu_ten = (cpu_seconds(pid) - cpu0) / dt
            browser.close()
        link = RigLink(c.session, "default")
        times = []
        for i in range(30):
            t = time.perf_counter()
            reply = link.preview({"lqr_i": {"q": [10 + 0.31 * i, 10, 100, 10, 100]}})
            pole_map_svg([("cl", "#00f", reply["design"]["closed_loop"]["poles"]),
                          ("ob", "#f80", reply["design"]["observer"]["poles"])])
            times.append((time.perf_counter() - t) * 1e3)
        link.close()
        rows += [("loop lateness p99, no browser", f"{p99_idle:.3f} ms", ""),
                 ("loop lateness p99, 10 headless Chromium pages", f"{p99_ten:.3f} ms",
                  f"{p99_ten / max(p99_idle, 1e-9):.2f}x (<= 1.5x)"),
                 ("console CPU, no browser / 10 pages", f"{cpu_idle * 100:.0f} % / {cpu_ten * 100:.0f} % of a core",
                  f"{(cpu_ten - cpu_idle) * 10:.1f} % of a core per client"),
                 ("websocket messages a client receives", f"{fps_idle:.0f}/s alone, {fps:.0f}/s with 10 pages",
                  ">= 30 state updates/s"),
                 ("slider -> preview design + pole map", f"p50 {np.percentile(times, 50):.1f} ms, "
                  f"p99 {np.percentile(times, 99):.1f} ms", "<= 100 ms")]
    finally:
        flying.set()
        time.sleep(0.1)
        c.close()
        stop(up, timeout=20)
    print_table(rows)


if __name__ == "__main__":
    main()
