"""Console benchmarks with real headless Chromium pages that sign in to ``helilab up``; prints a table.

Run: ``python benchmarks/bench_app.py [--quick]``. The lab runs with its sign-in, leases and
access control; its admin holds the lease over the bus and weaves the stick, so poses and plots
change every frame. Measured, in one run:

- loop lateness p99 and console CPU with no page, then with 50 signed-in spectators (10
  software-rendered Chromium pages, the rest raw websocket clients that sign in as a page does);
- sign-in to first frame in a 1280x800 Chromium page (the click on "Sign in" to the status bar
  and the first plot values drawn, the page's own clock; it includes the lease authority's
  password hash), a reload's resume from the stored session token to the same, and the lease
  authority's reply to a sign-in on its own, so the hash's share is in the same table;
- the websocket frames a signed-in client receives, and a tuning preview's round trip.

``--quick``: a short run (2 pages, 3 raw clients, 2 sign-ins, 1 s windows) to check it works.
``--cost [ROOT ...]``: only what one 1280x800 signed-in page costs (bytes in its first 10 s from
the click on "Sign in", bytes per second while the rig flies), against the lab of each checkout ROOT (default: this
one) in turn, twice, so a before → after pair (``--cost OLD NEW``) is measured side by side.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.console.link import RigLink  # noqa: E402
from app.console.polemap import pole_map_svg  # noqa: E402
from benchmarks.console_lab import (AK, FIRST_FRAME_JS, ROOT, STUDENT_PASSWORD, RawSpectators,  # noqa: E402
                                    SignedLab, Spectator, ask, cpu_seconds)
from benchmarks.table import Table, print_table  # noqa: E402
from tests.app.conftest import ARGS, CHROMIUM, DESKTOP, close_notices, sign_in  # noqa: E402

SMALL = {"width": 200, "height": 150}     # ten software-rendered WebGL pages share two cores


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


def launch_on(p, cpu: int):
    """Chromium kept on ``cpu`` (it and its children inherit the affinity), as students' machines would be."""
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        return p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    finally:
        os.sched_setaffinity(0, cpus)


def marks(pg, timeout: float = 120.0, click: bool = False) -> dict:
    """The page's clock marks of :data:`FIRST_FRAME_JS` once the status bar and plot values are drawn."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        h = pg.evaluate("window.__helilab_bench")
        drawn = h and h["status"] is not None and h["latest"] is not None
        if drawn and (not click or None not in (h["click"], h["gone"])):
            return h
        time.sleep(0.05)
    raise TimeoutError(f"no first frame within {timeout} s: {pg.evaluate('window.__helilab_bench')}")


def first_frames(browser, url: str, users: list[str]):
    """Sign in on a fresh 1280x800 page per user, then reload it: rows of sign-in and resume to first frame."""
    signin, status, gone, resume = [], [], [], []
    for user in users:
        ctx = browser.new_context(viewport=DESKTOP)
        ctx.add_init_script(FIRST_FRAME_JS)
        try:
            pg = ctx.new_page()
            pg.goto(url)
            ready_form(pg)
            sign_in(pg, user, STUDENT_PASSWORD)
            h = marks(pg, click=True)
            signin.append(max(h["status"], h["latest"]) - h["click"])
            status.append(h["status"] - h["click"])
            gone.append(h["gone"] - h["click"])
            pg.reload()
            h = marks(pg)
            resume.append(max(h["status"], h["latest"]))           # from the reload's navigation start
        finally:
            ctx.close()
    n = len(users)
    yield ("sign-in to first frame: click → status bar and first plot values",
           f"p50 {pct(signin, 50):.0f} ms, max {max(signin):.0f} ms (n = {n}); the form gone p50 "
           f"{pct(gone, 50):.0f} ms, the bar p50 {pct(status, 50):.0f} ms", "<= 1 s")
    yield ("reload (resume from the session token) to first frame", f"p50 {pct(resume, 50):.0f} ms, "
           f"max {max(resume):.0f} ms (n = {n}), from the reload's start: page, scripts, websocket", "")


def ready_form(pg) -> None:
    """Wait for the sign-in form and close the software-WebGL notice that covers it, as a person would."""
    pg.get_by_role("button", name="Sign in").wait_for(timeout=120000)
    close_notices(pg, 10000)


def open_small(browser, url: str, user: str):
    """A 200x150 page signed in as ``user`` (a spectator), its status bar drawn."""
    pg = browser.new_context(viewport=SMALL).new_page()
    pg.goto(url)
    ready_form(pg)
    sign_in(pg, user, STUDENT_PASSWORD, enter=True)     # a late WebGL notice covers a 200x150 page's button
    pg.locator(".helilab-status").first.wait_for(state="attached", timeout=120000)
    return pg


def authority_signin(lab: SignedLab, user: str, n: int):
    """The lease authority's reply to a sign-in alone (argon2id at its production cost), over the bus."""
    xs = []
    for i in range(n):
        t0 = time.monotonic()
        got = ask(lab.client.session, AK["signin"], {"name": user, "password": STUDENT_PASSWORD, "client": f"bench{i}"})
        xs.append((time.monotonic() - t0) * 1e3)
        if not got.get("token"):
            raise RuntimeError(f"sign-in refused: {got}")
    yield ("of which the lease authority's reply to the sign-in (password hash)",
           f"p50 {pct(xs, 50):.0f} ms, max {max(xs):.0f} ms (n = {n})", "")


def rates(counter: Spectator, seconds: float) -> tuple[float, float]:
    """(websocket frames/s, rig pose updates/s) the counter receives over ``seconds``."""
    f0, p0, t0 = counter.frames, counter.poses, time.monotonic()
    time.sleep(seconds)
    dt = time.monotonic() - t0
    return (counter.frames - f0) / dt, (counter.poses - p0) / dt


def preview_rows(lab: SignedLab, n: int):
    link = RigLink(lab.client.session, "default")
    times = []
    try:
        for i in range(n):
            t = time.perf_counter()
            reply = link.preview({"lqr_i": {"q": [10 + 0.31 * i, 10, 100, 10, 100]}})
            pole_map_svg([("cl", "#00f", reply["design"]["closed_loop"]["poles"]),
                          ("ob", "#f80", reply["design"]["observer"]["poles"])])
            times.append((time.perf_counter() - t) * 1e3)
    finally:
        link.close()
    yield ("slider → preview design + pole map", f"p50 {pct(times, 50):.1f} ms, p99 {pct(times, 99):.1f} ms "
           f"(n = {n})", "<= 100 ms")


def run(quick: bool) -> int:
    from playwright.sync_api import sync_playwright

    n_pages, n_raw, n_signin, win = (2, 3, 2, 1.0) if quick else (10, 40, 5, 4.0)
    signers = [f"signin{i}" for i in range(n_signin)]
    paged = [f"page{i:02d}" for i in range(n_pages)]
    raws = [f"raw{i:02d}" for i in range(n_raw)]          # raws[0] is this process's frame counter
    table = Table(f"Console: helilab up with sign-in, {n_pages} Chromium pages + {n_raw} raw clients "
                  f"(load average {os.getloadavg()[0]:.1f} at the start)")
    student_cpu = max(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory(prefix="helilab-bench-app-") as d:
        lab = SignedLab(Path(d), signers + paged + raws)
        counter = spectators = None
        got: dict[str, float] = {}
        try:
            lab.fly()
            time.sleep(3)
            pid = lab.ui_pid()

            def idle():
                cpu0, t0 = cpu_seconds(pid), time.monotonic()
                got["p99_idle"] = lab.lateness_p99(win)
                got["cpu_idle"] = (cpu_seconds(pid) - cpu0) / (time.monotonic() - t0)
                yield ("loop lateness p99, the rig flying, no page", f"{got['p99_idle']:.3f} ms", "")

            table.measure("idle", idle)
            counter = Spectator(lab.url, poses=True)
            counter.sign_in(raws[0], STUDENT_PASSWORD)
            time.sleep(2)
            got["fps_alone"], got["poses_alone"] = rates(counter, 3.0 if quick else 5.0)
            with sync_playwright() as p:
                browser = launch_on(p, student_cpu)
                table.measure("sign-in", lambda: first_frames(browser, lab.url, signers))
                table.measure("authority", lambda: authority_signin(lab, signers[0], n_signin))
                spectators = RawSpectators(lab.url, raws[1:], cpu=student_cpu)
                pages = [open_small(browser, lab.url, u) for u in paged]
                spectators.wait_ready(120 + 10 * n_raw)
                time.sleep(3)

                def loaded():
                    f0, n0, cpu0, t0 = counter.frames, counter.poses, cpu_seconds(pid), time.monotonic()
                    p99 = lab.lateness_p99(win)
                    dt = time.monotonic() - t0
                    fps, cpu = (counter.frames - f0) / dt, (cpu_seconds(pid) - cpu0) / dt
                    poses = (counter.poses - n0) / dt
                    n = n_pages + n_raw
                    yield (f"loop lateness p99, {n} signed-in spectators ({n_pages} pages, {n_raw} raw)",
                           f"{p99:.3f} ms vs {got['p99_idle']:.3f} ms idle", f"{p99 / max(got['p99_idle'], 1e-9):.2f}x "
                           "(<= 1.5x)")
                    yield (f"console CPU, no page / {n} spectators", f"{got['cpu_idle'] * 100:.0f} % / {cpu * 100:.0f} % "
                           f"of a core", f"{(cpu - got['cpu_idle']) * 100 / n:.2f} % of a core per spectator")
                    yield ("rig pose updates a signed-in client receives", f"{got['poses_alone']:.0f}/s alone, "
                           f"{poses:.0f}/s with {n} spectators", ">= 30 state updates/s")
                    yield ("websocket frames it receives (messages batched)", f"{got['fps_alone']:.0f}/s alone, "
                           f"{fps:.0f}/s with {n} spectators", "")

                t_loaded = time.monotonic()
                table.measure("loaded", loaded)
                for pg in pages:
                    pg.context.close()
                browser.close()
            frames = spectators.close()
            spectators = None
            dt = time.monotonic() - t_loaded
            if frames:
                table.row("frames each raw spectator was sent over its whole stay", f"min {min(frames)}, median "
                          f"{np.median(frames):.0f} (n = {len(frames)}; the loaded window alone {dt:.0f} s)", "")
            table.measure("preview", lambda: preview_rows(lab, 10 if quick else 30))
        finally:
            if spectators is not None:
                spectators.close()
            if counter is not None:
                counter.close()
            lab.close()
    print(f"load average at the end {os.getloadavg()[0]:.1f}", flush=True)
    return 1 if table.failed else 0


def bytes_sent(port: int) -> int:
    """Bytes the console has sent on its open connections (``ss``'s bytes_sent, server side)."""
    import re
    import subprocess

    out = subprocess.run(["ss", "-tinH", "state", "established", f"sport = :{port}"], capture_output=True,
                         text=True, check=True).stdout
    return sum(int(m) for m in re.findall(r"bytes_sent:(\d+)", out))


def page_cost(root: Path, settle_s: float = 10.0, measure_s: float = 10.0) -> tuple[float, float]:
    """(bytes the console sends one 1280x800 page in its first ``settle_s``: page, scripts and the
    sign-in form, then ``settle_s`` from the click on "Sign in" (the scene, GUI, the flight so
    far), at least until its first frame; bytes/s after that); the page signs in as a student
    where the lab asks (a checkout without sign-in shows the console at once, from its load)."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="helilab-bench-cost-") as d:
        lab = SignedLab(Path(d), ["viewer"], root)
        try:
            lab.fly()
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                ctx = browser.new_context(viewport=DESKTOP)
                ctx.add_init_script(FIRST_FRAME_JS)
                pg = ctx.new_page()
                t0 = time.monotonic()
                pg.goto(lab.url)
                form, status = pg.get_by_role("button", name="Sign in"), pg.locator(".helilab-status")
                while not (form.count() or status.count()) and time.monotonic() - t0 < 120:
                    pg.wait_for_timeout(100)
                if form.count():
                    ready_form(pg)
                    t0 = time.monotonic()              # its first seconds signed in, from the click
                    sign_in(pg, "viewer", STUDENT_PASSWORD)
                marks(pg)
                pg.wait_for_timeout(max(0.0, 1e3 * (settle_s - (time.monotonic() - t0))))
                on_connect = bytes_sent(lab.port)        # page, scripts, sign-in and the websocket so far
                pg.wait_for_timeout(1e3 * measure_s)
                rate = (bytes_sent(lab.port) - on_connect) / measure_s
                browser.close()
            return float(on_connect), rate
        finally:
            lab.close()


def cost_rows(roots: list[Path], rounds: int = 2) -> list[tuple[str, str, str]]:
    """What one page costs for each checkout in ``roots`` (before → after), measured in turn
    ``rounds`` times so both see the same machine; each figure is the median of its rounds."""
    got: dict[Path, list[tuple[float, float]]] = {r: [] for r in roots}
    for _ in range(rounds):
        for root in roots:
            got[root].append(page_cost(root))
    conn = [float(np.median([c for c, _ in got[r]])) for r in roots]
    rate = [float(np.median([b for _, b in got[r]])) for r in roots]
    return [("one 1280x800 page, its first 10 s signed in (page, scripts, sign-in, scene, GUI)",
             " → ".join(f"{c / 1e6:.2f} MB" for c in conn), "<= 1.5 MB"),
            ("one page while the rig flies", " → ".join(f"{b / 1e3:.0f} KB/s" for b in rate), "<= 150 KB/s")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="a short run: 2 pages, 3 raw clients, 2 sign-ins")
    ap.add_argument("--cost", nargs="*", type=Path, metavar="ROOT", help="only one page's cost, per checkout")
    args = ap.parse_args()
    if args.cost is not None:
        print_table(cost_rows(args.cost or [ROOT]))
        return
    sys.exit(run(args.quick))


if __name__ == "__main__":
    main()
