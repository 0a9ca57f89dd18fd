"""How soon a student's page shows a TA's Kill and a hand-over: from the kill's put on the bus to
the status bar reading KILLED, and from the lease's grant to the student seen on the bus to the
page saying "flown by you", in a signed-in 1280x800 Chromium page, p50/p95; prints a table.

Run: ``python benchmarks/bench_notice.py [--quick] [--hogs]``. The lab is ``helilab up`` with its
sign-in and leases; the pilot holds the lease over the bus and arms with the lease's key between
two kills, the student's page watches (a spectator). Then the hand-overs: the student queues
(over the bus, as herself), the pilot leaves, the lease authority checks the rig on its table and
grants the student the lease; she leaves and the pilot takes it back. ``--hogs``: two CPU-busy
processes beside the lab, as on a shared lab PC. Both clocks are this machine's wall clock (the
page's ``Date.now()`` and this process's ``time.time()``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.bus import keys  # noqa: E402
from benchmarks.console_lab import AK, STUDENT_PASSWORD, SignedLab, ask  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.app.conftest import ARGS, CHROMIUM, DESKTOP, PILOT, PILOT_PASSWORD, close_notices, sign_in  # noqa: E402

K = keys.RigKeys("default")
# the page's wall clock when its status bar first reads KILLED after window.__helilab_kill was reset
WATCH_JS = """() => {
  window.__helilab_kill = null;
  const bar = () => document.querySelector('.helilab-status');
  const look = () => {
    const b = bar();
    if (window.__helilab_kill === null && b && b.textContent.includes('KILLED')) window.__helilab_kill = Date.now();
  };
  if (window.__helilab_obs) window.__helilab_obs.disconnect();
  window.__helilab_obs = new MutationObserver(look);
  window.__helilab_obs.observe(document, {subtree: true, childList: true, characterData: true});
}"""

# the page's wall clock when its lease line first says the rig is this user's
MINE_JS = """() => {
  window.__helilab_mine = null;
  const look = () => {
    const el = document.querySelector('.helilab-lease');
    if (window.__helilab_mine === null && el && el.textContent.includes('flown by you')) window.__helilab_mine = Date.now();
  };
  if (window.__helilab_obs) window.__helilab_obs.disconnect();
  window.__helilab_obs = new MutationObserver(look);
  window.__helilab_obs.observe(document, {subtree: true, childList: true, characterData: true});
}"""


def arm(lab: SignedLab, token: str) -> None:
    """Arm as the lease's operator: its epoch and key (the lease authority gives them to the pilot)."""
    got = ask(lab.client.session, AK["request"], {"token": token, "do": "lease_key"})
    lab.client.put(K.arm, {"epoch": got["epoch"], "lease": got["lease_key"]})


def page_mark(pg, name: str, what: str, timeout: float = 30.0) -> float:
    """The page's wall clock [ms] its watch script wrote to ``window[name]``, once it has."""
    deadline = time.monotonic() + timeout
    while (seen := pg.evaluate(f"window.{name}")) is None:
        if time.monotonic() > deadline:
            raise TimeoutError(f"the page never {what}")
        time.sleep(0.01)
    return seen


def trials(lab: SignedLab, pg, token: str, n: int) -> list[float]:
    out = []
    for _ in range(n):
        arm(lab, token)
        deadline = time.monotonic() + 30
        while "ARMED" not in pg.locator(".helilab-status").first.inner_text():
            if time.monotonic() > deadline:
                raise TimeoutError("the page never showed ARMED")
            time.sleep(0.05)
        pg.evaluate(WATCH_JS)
        t0 = time.time() * 1000
        lab.client.put(K.kill, {})
        out.append(page_mark(pg, "__helilab_kill", "showed KILLED") - t0)
        time.sleep(0.5)
    return out


def wait_operator(lab: SignedLab, name: str, timeout: float = 60.0) -> float:
    """This process's wall clock [ms] when the lease on the bus first names ``name`` its operator."""
    deadline = time.monotonic() + timeout
    while not (lab.client.lease.get("operator") == name and lab.client.lease.get("state") == "leased"):
        if time.monotonic() > deadline:
            raise TimeoutError(f"the lease never went to {name}: {dict(lab.client.lease)}")
        time.sleep(0.002)
    return time.time() * 1000


def handovers(lab: SignedLab, pg, token: str, who: str, student: str, n: int) -> list[float]:
    """``n`` hand-overs from the pilot to ``who`` (``student``: her token): the grant on the bus →
    her page's "flown by you"."""
    out, session = [], lab.client.session
    for _ in range(n):
        ask(session, AK["request"], {"token": student, "do": "join"})
        pg.evaluate(MINE_JS)
        ask(session, AK["request"], {"token": token, "do": "leave"})
        t0 = wait_operator(lab, who)
        out.append(page_mark(pg, "__helilab_mine", "said the rig is hers") - t0)
        ask(session, AK["request"], {"token": student, "do": "leave"})
        ask(session, AK["request"], {"token": token, "do": "browsers", "count": 1})
        ask(session, AK["request"], {"token": token, "do": "join"})
        wait_operator(lab, PILOT)
        time.sleep(0.5)
    return out


def hogs(on: bool) -> list[subprocess.Popen]:
    code = "while True: pass"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(2)] if on else []


def run(quick: bool, loaded: bool) -> int:
    from playwright.sync_api import sync_playwright

    n = 3 if quick else 20
    table = Table(f"A TA's Kill and a hand-over on a student's page ({'two CPU-busy processes beside the lab' if loaded else 'idle'}; "
                  f"load average {os.getloadavg()[0]:.1f} at the start)")
    with tempfile.TemporaryDirectory(prefix="helilab-bench-notice-") as d:
        lab = SignedLab(Path(d), ["ann"])
        busy = []
        try:
            token = ask(lab.client.session, AK["signin"], {"name": PILOT, "password": PILOT_PASSWORD, "client": "bench"})["token"]
            ask(lab.client.session, AK["request"], {"token": token, "do": "browsers", "count": 1})
            ask(lab.client.session, AK["request"], {"token": token, "do": "join"})
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                pg = browser.new_context(viewport=DESKTOP).new_page()
                pg.goto(lab.url)
                pg.get_by_role("button", name="Sign in").wait_for(timeout=120000)
                close_notices(pg, 10000)
                sign_in(pg, "ann", STUDENT_PASSWORD)
                pg.locator(".helilab-status").first.wait_for(timeout=120000)
                busy = hogs(loaded)
                time.sleep(2)

                def rows():
                    ms = trials(lab, pg, token, n)
                    yield ("kill on the bus → KILLED in the student's status bar",
                           f"p50 {np.percentile(ms, 50):.0f} ms, p95 {np.percentile(ms, 95):.0f} ms, "
                           f"max {max(ms):.0f} ms (n = {n}, load {os.getloadavg()[0]:.1f} at the end)", "p95 <= 500 ms")

                table.measure("kill", rows)
                ann = ask(lab.client.session, AK["signin"], {"name": "ann", "password": STUDENT_PASSWORD,
                                                             "client": "bench"})["token"]

                def handover_rows():
                    ms = handovers(lab, pg, token, "ann", ann, max(3, n // 2))
                    yield ("hand-over: the grant on the bus → \"flown by you\" on the student's page",
                           f"p50 {np.percentile(ms, 50):.0f} ms, p95 {np.percentile(ms, 95):.0f} ms, "
                           f"max {max(ms):.0f} ms (n = {len(ms)}, load {os.getloadavg()[0]:.1f} at the end)",
                           "p95 <= 500 ms")

                table.measure("hand-over", handover_rows)
                browser.close()
        finally:
            for h in busy:
                h.kill()
            lab.close()
    return 1 if table.failed else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 kills instead of 20, to check it works")
    ap.add_argument("--hogs", action="store_true", help="two CPU-busy processes beside the lab")
    args = ap.parse_args()
    sys.exit(run(args.quick, args.hogs))


if __name__ == "__main__":
    main()
