"""What the console benchmarks share: a signed-in ``helilab up`` flown over the bus, spectators
that sign in (Chromium pages and raw websocket clients), and the page-side clock of a first frame.

Run as ``python -m benchmarks.console_lab [--poses] URL PASSWORD USER ...`` it is the raw
spectators' process: each USER signs in on its own websocket, ``ready N`` is printed once all
have; each input line ``count`` is answered ``count F1 F2 ...`` (the websocket frames each was
sent so far; with ``--poses`` the rig's pose updates, which each then goes on decoding), and at
the end of its input it prints ``frames F1 F2 ...`` and exits.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from backend.access.service import access_keys  # noqa: E402
from backend.bus import keys  # noqa: E402
from backend.launch.processes import PROGRAMS  # noqa: E402
from tests.app.conftest import PILOT, PILOT_PASSWORD, RawPage, add_user  # noqa: E402
from tests.labproc import Client, free_port, stop, wait_for  # noqa: E402

STUDENT_PASSWORD = "spectator-bench-password"
AK = access_keys("default")

# installed in every page before its scripts: the page's own clock (ms since its navigation
# started) at the click on "Sign in", when the form has gone (the lease authority answered), at
# the status bar's first drawing and at the first plot values (the first telemetry-driven change)
FIRST_FRAME_JS = """(() => {
  const h = window.__helilab_bench = {click: null, gone: null, status: null, latest: null};
  document.addEventListener('click', ev => {
    const b = ev.target && ev.target.closest ? ev.target.closest('button') : null;
    if (b && b.textContent.trim() === 'Sign in' && h.click === null) h.click = performance.now();
  }, true);
  const obs = new MutationObserver(() => {
    if (h.status === null && document.querySelector('.helilab-status')) h.status = performance.now();
    if (h.latest === null) {
      for (const el of document.querySelectorAll('.helilab-latest')) {
        if (el.textContent.trim()) { h.latest = performance.now(); break; }
      }
    }
    if (h.click !== null && h.gone === null &&
        ![...document.querySelectorAll('button')].some(b => b.textContent.trim() === 'Sign in')) h.gone = performance.now();
    if (h.status !== null && h.latest !== null && (h.click === null || h.gone !== null)) obs.disconnect();
  });
  obs.observe(document, {subtree: true, childList: true, characterData: true});
})();"""


def add_students(data: Path, names: list[str], workers: int = 2) -> None:
    """``helilab users add NAME --role student`` for each name (two at a time: each hashes its password)."""
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda n: add_user(data, n, "student", STUDENT_PASSWORD, group="bench"), names))


def ask(session, key: str, body: dict, timeout: float = 30.0) -> dict:
    """One query to the lease authority, its JSON reply."""
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=timeout):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


class SignedLab:
    """``helilab up`` from the checkout ``root`` with its data in ``data`` (an admin ``pilot`` made
    first, then ``students``, password :data:`STUDENT_PASSWORD`), on free ports, its output in ``data/up.log``; a client on its router signed in as the
    console, and (``fly``) the pilot's lease taken over the bus, the rig armed and its stick weaved
    at 50 Hz (each joystick message is the operator's heartbeat), so poses and plots change every
    frame. A checkout whose lab has no access file (no sign-in) is flown on an open router."""

    def __init__(self, data: Path, students: list[str] = (), root: Path = ROOT, *extra: str) -> None:
        self.data = data
        add_user(data, PILOT, "admin", PILOT_PASSWORD)     # first: it makes the database
        add_students(data, list(students))
        self.endpoint, self.port = f"tcp/127.0.0.1:{free_port()}", free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = open(data / "up.log", "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "backend.cli", "up", "--port", str(self.port), "--listen", self.endpoint,
             "--data", str(data), "--recordings", str(data / "recordings"), "--foxglove-port", str(free_port()),
             "--slot", "1400", "--idle", "86000", *extra],
            cwd=root, env={**os.environ, "PYTHONUNBUFFERED": "1", "HELILAB_DATA": str(data)},
            stdout=self.log, stderr=subprocess.STDOUT)
        self._done = threading.Event()
        self.client: Client | None = None
        try:
            wait_for(lambda: self._listening() or self.proc.poll() is not None, 90, "the lab's router")
            access = data / "lab-access.json"
            self.client = Client(self.endpoint, telemetry=False, lab_config=access if access.exists() else None)
            self.client.wait_alive(180)
            wait_port(self.port)
        except Exception:
            self.close()
            raise

    def _listening(self) -> bool:
        import socket

        host, port = self.endpoint.split("/", 1)[1].rsplit(":", 1)
        with socket.socket() as s:
            return s.connect_ex((host, int(port))) == 0

    @property
    def signed(self) -> bool:
        return (self.data / "lab-access.json").exists()

    def fly(self) -> None:
        """Take the pilot's lease (over the bus, where the lab has leases), arm, weave the stick."""
        c = self.client
        if self.signed:
            tok = ask(c.session, AK["signin"], {"name": PILOT, "password": PILOT_PASSWORD, "client": "bench"})
            if not tok.get("token"):
                raise RuntimeError(f"the pilot's sign-in failed: {tok}")
            # the pilot's console is open (as a console reports it), so the lease is claimed and lasts
            ask(c.session, AK["request"], {"token": tok["token"], "do": "browsers", "count": 1})
            ask(c.session, AK["request"], {"token": tok["token"], "do": "join"})
            wait_for(lambda: c.lease.get("operator") == PILOT and c.lease.get("state") == "leased", 60, "the lease")
        threading.Thread(target=self._weave, daemon=True, name="bench-stick").start()

    def _weave(self) -> None:
        k, rk = 0, keys.RigKeys("default")
        self.client.put(rk.arm, {})
        while not self._done.is_set():
            if k % 250 == 0:
                self.client.put(rk.arm, {})          # again, should a busy machine have lost the first
            self.client.put(rk.joystick, {"x": 0.5 * np.sin(0.05 * k), "y": -0.3, "held": True})
            k += 1
            time.sleep(0.02)

    def lateness_p99(self, seconds: float) -> float:
        """The loop's lateness p99 [ms] over a 5 s health window that starts after now."""
        time.sleep(5.5 + seconds)
        return float(self.client.health[-1]["lateness_p99_ms"])

    def ui_pid(self) -> int:
        """The console process (``helilab up``'s child running the console's program)."""
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    cmd = (d / "cmdline").read_bytes().split(b"\0")
                    stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                if int(stat[1]) == self.proc.pid and PROGRAMS["console"].encode() in cmd:
                    return int(d.name)
        raise RuntimeError("no ui process found")

    def close(self) -> None:
        self._done.set()
        time.sleep(0.1)
        if self.client is not None:
            self.client.close()
        stop(self.proc, timeout=20)
        self.log.close()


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


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Spectator(RawPage):
    """A raw websocket page that signs in as a person's page would, then counts the websocket
    frames it is sent; with ``poses`` it goes on decoding them and counts the rig's pose updates
    (the orientation messages of its busiest ``/rig`` node), else it stops decoding (that would
    cost this machine more than the console)."""

    def __init__(self, url: str, poses: bool = False) -> None:
        self.frames, self.decoding, self.keep_decoding = 0, True, poses
        self.orientations: dict[str, int] = {}
        super().__init__(url)

    @property
    def poses(self) -> int:
        """Pose updates of the rig received so far."""
        return max((n for k, n in self.orientations.items() if k.startswith("/rig")), default=0)

    def _read(self) -> None:
        while True:
            try:
                raw = self.ws.recv()
            except Exception:  # noqa: BLE001 - the socket closed: the reader ends
                return
            self.frames += 1
            if not self.decoding or isinstance(raw, str):
                continue
            size = int.from_bytes(raw[8:16], "little")
            inner = self._decode(self._dctx.decompress(raw[16:16 + size]))
            got = [m for m in inner.get("messages", []) if isinstance(m, dict)]
            for m in got:
                if m.get("type") == "SetOrientationMessage":
                    name = str(m.get("name"))
                    self.orientations[name] = self.orientations.get(name, 0) + 1
            with self._lock:
                if self.messages is not None:
                    self.messages.extend(got)

    def sign_in(self, user: str, password: str, timeout: float = 180.0) -> None:
        super().sign_in(user, password, timeout)
        self.decoding = self.keep_decoding
        with self._lock:
            self.messages = None        # nothing kept from here on


class RawSpectators:
    """The raw spectators' process (kept on ``cpu``, as students' machines would be), signed in as ``users``."""

    def __init__(self, url: str, users: list[str], cpu: int | None = None, poses: bool = False) -> None:
        self.n = len(users)
        self.lines: list[str] = []
        pre = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
        self.proc = subprocess.Popen([sys.executable, "-m", "benchmarks.console_lab", *(["--poses"] if poses else []),
                                      url, STUDENT_PASSWORD, *users],
                                     cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     preexec_fn=pre)
        threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True).start()

    def wait_ready(self, timeout: float) -> None:
        wait_for(lambda: any(ln.startswith("ready") for ln in self.lines) or self.proc.poll() is not None,
                 timeout, f"{self.n} raw spectators signed in")
        if not any(ln.startswith("ready") for ln in self.lines):
            raise RuntimeError(f"the raw spectators stopped: {''.join(self.lines)[-500:]}")

    def counts(self, timeout: float = 10.0) -> list[int]:
        """What each has received so far: websocket frames (with ``poses``: the rig's pose updates)."""
        before = sum(ln.startswith("count") for ln in self.lines)
        self.proc.stdin.write("count\n")
        self.proc.stdin.flush()
        wait_for(lambda: sum(ln.startswith("count") for ln in self.lines) > before, timeout, "the spectators' counts")
        return [int(x) for x in [ln for ln in self.lines if ln.startswith("count")][-1].split()[1:]]

    def close(self) -> list[int]:
        """End them; what each was sent (websocket frames)."""
        self.proc.stdin.close()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        time.sleep(0.2)
        got = [ln for ln in self.lines if ln.startswith("frames")]
        return [int(x) for x in got[-1].split()[1:]] if got else []


def _spectators_main(url: str, password: str, users: list[str], poses: bool = False) -> None:
    pages = []
    for name in users:
        pg = Spectator(url, poses=poses)
        pg.sign_in(name, password)
        pages.append(pg)
    print(f"ready {len(pages)}", flush=True)
    for line in sys.stdin:                  # until the benchmark closes our input
        if line.strip() == "count":
            print("count " + " ".join(str(p.poses if poses else p.frames) for p in pages), flush=True)
    print("frames " + " ".join(str(p.frames) for p in pages), flush=True)
    for pg in pages:
        pg.close()


if __name__ == "__main__":
    _poses = sys.argv[1] == "--poses"
    _args = sys.argv[2:] if _poses else sys.argv[1:]
    _spectators_main(_args[0], _args[1], _args[2:], poses=_poses)
