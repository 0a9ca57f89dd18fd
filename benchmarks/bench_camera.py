"""Camera benchmarks: glass-to-glass latency WebRTC vs MJPEG, the service's CPU and bandwidth per
viewer, loop lateness with the camera and five viewers.

Real processes on loopback: a router, the backend, ``helilab camera --source test`` (640x480,
30 fps) and Debian's headless Chromium opening the camera's signed player page (no console
around it, so a screenshot is quick and its time bounds the latency tightly). Glass-to-glass is
from the tick's arrival at this process's subscriber to the screenshot that shows it (the tick is
read back from the frame's barcode); each figure is the middle of the screenshot's own time span.

Run: ``python benchmarks/bench_camera.py [--quick]``; prints a table.
"""

from __future__ import annotations

import argparse
import io
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from backend.bus.camera import load_secret, signed_query  # noqa: E402
from backend.camera.barcode import read  # noqa: E402
from benchmarks.bench_foxglove import cpu_seconds  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import Client, free_port, helilab, stop  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]


def percentile(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


class Rig:
    """Router, backend and (optionally) the camera, with a telemetry client."""

    def __init__(self, camera: bool) -> None:
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.router = helilab("router", "--listen", self.ep)
        time.sleep(0.8)
        self.backend = helilab("backend", "--connect", self.ep)
        self.client = Client(self.ep)
        self.client.wait_alive()
        self.port = free_port()
        self.camera = helilab("camera", "--connect", self.ep, "--source", "test", "--port", str(self.port)) \
            if camera else None
        if camera:
            time.sleep(4.0)
        self.secret = load_secret()

    def player(self, mode: str) -> str:
        return f"http://127.0.0.1:{self.port}/player?{signed_query(self.secret, 'default')}&mode={mode}"

    def lateness(self, seconds: float) -> tuple[float, int]:
        """Mean of the health's p99 lateness [ms] over ``seconds``, and overruns meanwhile."""
        time.sleep(5.5)                                 # a health window of this configuration only
        first = self.client.health[-1]
        time.sleep(seconds)
        hs = [h for h in list(self.client.health) if h["ticks"] > first["ticks"]]
        over0 = first["overruns"]
        return statistics.mean(h["lateness_p99_ms"] for h in hs), hs[-1]["overruns"] - over0

    def close(self) -> None:
        self.client.close()
        if self.camera is not None:
            stop(self.camera)
        stop(self.backend)
        stop(self.router)


def arrival(client: Client, seq: int) -> float | None:
    for t, tm in reversed(list(client.telemetry)):        # a copy: the subscriber appends meanwhile
        if tm.seq <= seq:
            return t if tm.seq == seq else None
    return None


def glass_to_glass(rig: Rig, browser, mode: str, n: int) -> tuple[list[float], float]:
    """``n`` latency samples [ms] over ``mode`` and the mean screenshot time [ms]."""
    pg = browser.new_page(viewport={"width": 660, "height": 500})
    try:
        pg.goto(rig.player(mode))
        pg.wait_for_function(f"document.body.dataset.transport === '{mode}'", timeout=20000)
        el = pg.locator("video:visible, img:visible").first
        el.wait_for(timeout=20000)
        pg.wait_for_timeout(1500)
        box = el.bounding_box()
        out, spans = [], []
        while len(out) < n:
            t0 = time.monotonic()
            png = pg.screenshot(clip=box)
            t1 = time.monotonic()
            seq = read(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")))
            at = arrival(rig.client, seq) if seq is not None else None
            if at is not None:
                out.append(((t0 + t1) / 2 - at) * 1000)
                spans.append((t1 - t0) * 1000)
            time.sleep(0.07)
        return out, statistics.mean(spans)
    finally:
        pg.close()


def webrtc_bytes(pg) -> float:
    return pg.evaluate("""async () => { let b = 0; (await window.helilabPeer.getStats()).forEach(
        r => { if (r.type === 'inbound-rtp' && r.kind === 'video') b += r.bytesReceived; }); return b; }""")


def mjpeg_rate(port: int, path: str, seconds: float) -> float:
    """Bytes per second an MJPEG viewer reading as fast as it can receives."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
        got, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            got += len(s.recv(1 << 16))
        return got / (time.monotonic() - t0)


def main() -> None:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n, secs = (20, 4.0) if args.quick else (60, 8.0)
    table = Table("Camera (test source, 640x480 at 30 fps)")
    base: dict[str, float] = {}

    def without() -> list:
        rig = Rig(camera=False)
        try:
            base["p99"], over = rig.lateness(secs)
        finally:
            rig.close()
        return [("loop lateness p99, no camera", f"{base['p99']:.3f} ms, {over} overruns", "")]

    table.measure("no camera", without)
    rig = Rig(camera=True)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            lat: dict[str, list[float]] = {}

            def latency(mode: str) -> list:
                lat[mode], span = glass_to_glass(rig, browser, mode, n)
                x = lat[mode]
                target = "p95 <= 200 ms" if mode == "webrtc" else "fallback"
                return [(f"glass-to-glass, {mode.upper()}, loopback (n = {len(x)})",
                         f"p50 {percentile(x, 50):.0f} ms, p95 {percentile(x, 95):.0f} ms, p99 {percentile(x, 99):.0f}"
                         f" ms (screenshot {span:.0f} ms)", target)]

            table.measure("webrtc", lambda: latency("webrtc"))
            table.measure("mjpeg", lambda: latency("mjpeg"))
            if "webrtc" in lat and "mjpeg" in lat:
                table.row("glass-to-glass p50, MJPEG / WebRTC", f"{percentile(lat['mjpeg'], 50) / percentile(lat['webrtc'], 50):.2f}x", "")

            def cpu() -> float:
                """The camera's CPU share [cores] over ``secs``, after 2 s to settle."""
                time.sleep(2.0)
                c0, t0 = cpu_seconds(rig.camera.pid), time.monotonic()
                time.sleep(secs)
                return (cpu_seconds(rig.camera.pid) - c0) / (time.monotonic() - t0)

            def viewers() -> list:
                rows = []
                idle = cpu()
                rows.append(("camera CPU, capturing, no viewer", f"{100 * idle:.1f} % of a core", ""))
                pg = browser.new_page()
                pg.goto(rig.player("webrtc"))
                pg.wait_for_function("document.body.dataset.transport === 'webrtc'", timeout=20000)
                b0, t0 = webrtc_bytes(pg), time.monotonic()
                one = cpu()
                rate = (webrtc_bytes(pg) - b0) / (time.monotonic() - t0)
                rows.append(("camera CPU, one WebRTC viewer", f"{100 * one:.1f} % of a core "
                             f"(+{100 * (one - idle):.1f} % for the viewer)", ""))
                rows.append(("bandwidth per WebRTC viewer (VP8)", f"{rate * 8 / 1e6:.2f} Mbit/s", ""))
                path = rig.player("mjpeg").split(f":{rig.port}", 1)[1].replace("/player", "/mjpeg")
                mj = mjpeg_rate(rig.port, path, secs)
                rows.append(("bandwidth per MJPEG viewer (JPEG q80)", f"{mj * 8 / 1e6:.2f} Mbit/s", ""))
                pages = [pg]
                for _ in range(4):
                    q = browser.new_page()
                    q.goto(rig.player("webrtc"))
                    pages.append(q)
                for q in pages:
                    q.wait_for_function("document.body.dataset.transport === 'webrtc'", timeout=30000)
                five = cpu()
                rows.append(("camera CPU, five WebRTC viewers", f"{100 * five:.1f} % of a core "
                             f"({100 * (five - idle) / 5:.1f} % per viewer)", ""))
                p99, over = rig.lateness(secs)
                ratio = p99 / max(base.get("p99", float("nan")), 1e-9)
                rows.append(("loop lateness p99, camera and five viewers", f"{p99:.3f} ms, {over} overruns "
                             f"({ratio:.2f}x no camera)", "<= 1.2x no camera"))
                for q in pages:
                    q.close()
                return rows

            table.measure("viewers", viewers)
            browser.close()
    finally:
        rig.close()


if __name__ == "__main__":
    main()
