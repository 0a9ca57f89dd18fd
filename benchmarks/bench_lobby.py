"""The lobby: its CPU with no page and with N signed-in pages, what each card sends, every rig's loop
lateness with and without the pages (side by side in one run), and how soon a stopped rig's card
says offline. Prints a table.

Run: ``python benchmarks/bench_lobby.py [--rigs 4] [--pages 10] [--window 10]``. The whole lab of
``helilab lab up --rigs N`` runs on this machine; the pages are websocket clients speaking viser's
protocol (no browser: Chromium pages would measure software WebGL, not the lobby), each signed in
with its own password, as a student's page is.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.access.acl import LabAccess  # noqa: E402
from backend.bus.keys import RigKeys  # noqa: E402
from backend.bus.session import open_session  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from tests.labproc import free_port, helilab, stop, wait_for  # noqa: E402

PASSWORD = "bench-lobby-password"
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def children(parent: int) -> dict[int, list[bytes]]:
    out = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent:
            out[int(pid)] = argv
    return out


PARTS = ((b"app.lobby", "lobby"), (b"app", "console"), (b"ui", "console"), (b"backend", "backend"), (b"record", "recorder"),
         (b"router", "router"), (b"access", "lease authority"), (b"index", "session index"), (b"guard", "link guard"),
         (b"replays", "replay service"))


def part_of(argv: list[bytes]) -> str:
    """What a process of ``lab up`` is, from its command line."""
    return next((name for word, name in PARTS if word in argv or any(a == word for a in argv)), "other")


def tree_cpu(roots: list[int]) -> dict[int, float]:
    """CPU seconds of each root and all its descendants (a backend's loop process is its child)."""
    ppid: dict[int, int] = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid[int(pid)] = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    out = {}
    for root in roots:
        tree, more = {root}, True
        while more:
            more = False
            for pid, pp in ppid.items():
                if pp in tree and pid not in tree:
                    tree.add(pid)
                    more = True
        total = 0.0
        for pid in tree:
            try:
                total += cpu_s(pid)
            except OSError:
                pass
        out[root] = total
    return out


class Page:
    """A signed-in lobby page without a browser, counting the card updates it is sent."""

    def __init__(self, url: str, user: str) -> None:
        from tests.app.conftest import RawPage

        self.raw = RawPage(url)
        wait_for(lambda: self.raw.find("GuiButtonMessage", "Sign in") is not None, 60, "the sign-in form")
        self.raw.set_value(self.raw.find("GuiTextMessage", "Name")["uuid"], user)
        self.raw.set_value(self.raw.find("GuiTextMessage", "Password")["uuid"], PASSWORD)
        time.sleep(0.2)
        self.raw.set_value(self.raw.find("GuiButtonMessage", "Sign in")["uuid"], True)

    def signed_in(self) -> bool:
        return self.raw.find("GuiButtonMessage", "Sign out") is not None

    def card_updates(self) -> list[tuple[float, str]]:
        """(arrival index, content) of every card update so far."""
        with self.raw._lock:
            return [(i, str((m.get("updates") or {}).get("content", ""))) for i, m in enumerate(self.raw.messages)
                    if m.get("type") == "GuiUpdateMessage" and "helilab-card" in str((m.get("updates") or {}).get("content", ""))]

    def count(self) -> int:
        with self.raw._lock:
            return len(self.raw.messages)


class Pilot:
    """Flies one rig for the busy window (so its card has something to show): signs in, takes the free
    rig's lease, arms under its epoch and holds the stick, a gentle climb with the pitch swinging."""

    def __init__(self, ep: str, access_file: Path, rig: str, user: str) -> None:
        import threading

        from tests.labproc import Client

        self.client = Client(ep, rig, telemetry=True, lab_config=access_file)
        k = RigKeys(rig)
        ok, reply = self.client.query(k.key("access/signin"), {"name": user, "password": PASSWORD, "client": "bench"},
                                      timeout=30)
        ok, reply = self.client.query(k.key("access/request"), {"token": reply["token"], "do": "join"})
        wait_for(lambda: self.client.lease.get("operator") == user and self.client.lease.get("state") == "leased",
                 20, f"{rig}'s lease")
        self.client.put(k.arm, {})
        wait_for(lambda: self.client.telemetry and self.client.latest().armed, 10, f"{rig} armed")
        self.client.put(k.manoeuvre, {"name": "takeoff"})
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._fly, args=(k,), daemon=True)
        self.thread.start()

    def _fly(self, k: RigKeys) -> None:
        """Heartbeats while the take-off climbs (a held stick would cancel it), then the stick swings the pitch."""
        import math

        t0 = time.monotonic()
        while not self.stop.wait(0.02):
            t = time.monotonic() - t0
            done = any(e.get("name") == "takeoff" and e.get("state") != "started" for e in list(self.client.events))
            self.client.put(k.joystick, {"x": 0.4 * math.sin(2 * t) if done else 0.0, "y": 0.0, "held": done,
                                         "client": "bench"})

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.client.put(RigKeys(self.client.rig).kill, {})
        self.client.close()


def lateness(health: dict[str, list], rigs: list[str], seconds: float) -> list[float]:
    time.sleep(seconds)
    return [health[r][-1]["lateness_p99_ms"] for r in rigs]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--pages", type=int, default=10)
    ap.add_argument("--window", type=float, default=10.0)
    args = ap.parse_args()
    data = Path(tempfile.mkdtemp())
    from tests.app.conftest import add_user

    for i in range(args.pages):
        add_user(data, f"s{i}", "student", PASSWORD)
    for i in range(args.rigs):
        add_user(data, f"p{i}", "student", PASSWORD)
    ep, lobby = f"tcp/127.0.0.1:{free_port()}", free_port()
    proc = helilab("lab", "up", "--rigs", str(args.rigs), "--data", str(data), "--listen", ep,
                   "--lobby-port", str(lobby), "--console-port", str(free_port()))
    rigs = [f"rig{i}" for i in range(1, args.rigs + 1)]
    url = f"http://127.0.0.1:{lobby}"
    table = Table(f"lobby: lab up --rigs {args.rigs}, {args.pages} signed-in pages, {args.window:.0f} s windows")
    pages: list[Page] = []
    try:
        wait_for(lambda: (data / "lab-access.json").exists(), 60, "the access file")
        port = int(ep.rsplit(":", 1)[1])
        wait_for(lambda: socket.socket().connect_ex(("127.0.0.1", port)) == 0, 120, "the lab router")
        access = LabAccess.load(data / "lab-access.json")
        health: dict[str, list] = {r: [] for r in rigs}
        with open_session("client", connect=[ep], auth=access.credentials("observer")) as s:
            subs = [s.declare_subscriber(RigKeys(r).health, lambda x, r=r: health[r].append(json.loads(x.payload.to_bytes())))
                    for r in rigs]
            wait_for(lambda: all(health.values()), 400, "every rig's health")
            from backend.launch.processes import serving

            wait_for(lambda: serving(url), 120, "the lobby")
            kids = children(proc.pid)
            lobby_pid = next(p for p, a in kids.items() if b"app.lobby" in a)
            time.sleep(5.5)
            c0, t0 = cpu_s(lobby_pid), time.monotonic()
            parts0 = tree_cpu(list(kids))
            idle = lateness(health, rigs, args.window)
            dt = time.monotonic() - t0
            cpu_idle = (cpu_s(lobby_pid) - c0) / dt
            by_part: dict[str, float] = {}
            for pid, cpu in tree_cpu(list(kids)).items():
                name = part_of(kids[pid])
                by_part[name] = by_part.get(name, 0.0) + (cpu - parts0.get(pid, cpu)) / dt
            pages = [Page(url, f"s{i}") for i in range(args.pages)]
            wait_for(lambda: all(p.signed_in() for p in pages), 120 + 30 * args.pages, "every page signed in")
            time.sleep(5.5)
            c0, t0 = cpu_s(lobby_pid), time.monotonic()
            busy = lateness(health, rigs, args.window)
            dt = time.monotonic() - t0
            cpu_busy = (cpu_s(lobby_pid) - c0) / dt
            pilots = [Pilot(ep, data / "lab-access.json", r, f"p{i}") for i, r in enumerate(rigs)]
            try:
                time.sleep(4.0)
                c0, t0 = cpu_s(lobby_pid), time.monotonic()
                n0 = [len(p.card_updates()) for p in pages]
                time.sleep(args.window)
                dt = time.monotonic() - t0
                cpu_fly = (cpu_s(lobby_pid) - c0) / dt
                per_card = [(len(p.card_updates()) - n) / dt / len(rigs) for p, n in zip(pages, n0)]
            finally:
                for pilot in pilots:
                    pilot.close()
            per_rig = sum(by_part.get(k, 0.0) for k in ("backend", "console", "recorder")) / len(rigs)
            shared = sum(v for k, v in by_part.items() if k not in ("backend", "console", "recorder"))
            table.row("CPU of the whole lab at rest, no page, by part (% of a core)", ", ".join(
                f"{k} {100 * v:.1f}" for k, v in sorted(by_part.items(), key=lambda kv: -kv[1])))
            table.row("CPU a rig adds at rest (its backend and loop, console, recorder) / the shared parts",
                      f"{100 * per_rig:.1f} % / {100 * shared:.1f} % of a core: {os.cpu_count()} cores hold about "
                      f"{max(0.0, (os.cpu_count() or 1) - shared) / max(1e-9, per_rig):.0f} rigs at rest")
            table.row("lobby CPU, no page / N signed-in pages", f"{100 * cpu_idle:.1f} % / {100 * cpu_busy:.1f} % of a "
                      f"core ({100 * (cpu_busy - cpu_idle) / max(1, args.pages):.2f} % per page)")
            table.row("lobby CPU, N pages, every rig flying", f"{100 * cpu_fly:.1f} % of a core")
            table.row("card updates per card and page, every rig flying",
                      f"median {statistics.median(per_card):.2f}/s, min {min(per_card):.2f}/s (drawn 4/s, sent on change)",
                      "≥ 2/s")
            table.row("loop lateness p99 at rest, no page → N pages (median of the rigs, worst)",
                      f"{statistics.median(idle):.3f} → {statistics.median(busy):.3f} ms "
                      f"({statistics.median(busy) / max(1e-9, statistics.median(idle)):.2f}×); worst "
                      f"{max(idle):.3f} → {max(busy):.3f} ms", "≤ 1.5× idle")
            took = []
            watcher = pages[0]
            for rig in rigs:
                backend = next(p for p, a in children(proc.pid).items()
                               if b"backend" in a and any(x.endswith(f"{rig}.toml".encode()) for x in a))
                before = len(watcher.card_updates())
                t_kill = time.monotonic()
                os.kill(backend, signal.SIGINT)
                mark = f'data-rig="{rig}"'
                wait_for(lambda: any(mark in c and 'data-state="offline"' in c
                                     for _, c in watcher.card_updates()[before:]), 20, f"{rig} offline")
                took.append(time.monotonic() - t_kill)
            table.row("backend stopped → its card says offline (a page's websocket)",
                      f"median {statistics.median(took):.2f} s, max {max(took):.2f} s (n = {len(took)})", "≤ 2 s")
            for sub in subs:
                sub.undeclare()
    finally:
        for p in pages:
            p.raw.close()
        stop(proc, timeout=60)
    return 1 if table.failed else 0


if __name__ == "__main__":
    sys.exit(main())
