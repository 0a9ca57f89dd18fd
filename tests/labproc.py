"""Real lab processes for tests: a Zenoh router, backends and plants on loopback, and a client."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

from backend.bus import keys
from backend.bus.messages import to_json
from backend.bus.telemetry import unpack_telemetry
from backend.bus.session import open_session

ROOT = Path(__file__).resolve().parent.parent


def ask(session, key: str, body: dict, timeout: float = 10.0) -> dict:
    """One query's JSON reply (its answer or its error), e.g. to the lease authority."""
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=timeout):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


# -- ports that cannot be lost to a parallel run -------------------------------------------------
#
# A port probed with bind(0) and closed again can be taken by anyone before the process it is for
# binds it. So: a Zenoh listener the test owns listens on port 0 and reports what it got
# (:func:`peer`); a router process listens on port 0 and the test reads its port from the
# listening socket that process holds (:func:`router`); a port handed to any other process
# (a web server's --port) is reserved (:func:`reserve_port`): outside the kernel's range for
# bind(0) and outgoing connections, and locked in a file, so no other reserving run takes it.

_PORTS_DIR = Path(tempfile.gettempdir()) / "helilab-test-ports"
_RESERVED: dict[int, int] = {}                   # port -> the lock file's descriptor, held for the run
_RESERVE_LOCK = threading.Lock()


def _ephemeral_range() -> tuple[int, int]:
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def _reservable() -> range:
    """Ports the kernel never picks by itself: below its ephemeral range (or above it)."""
    low, high = _ephemeral_range()
    return range(20000, low) if low - 20000 >= 2000 else range(high + 1, 65536)


def _reserve(port: int) -> bool:
    """Lock ``port``'s file and check it is bindable now; keep the lock for the run (caller holds
    ``_RESERVE_LOCK``)."""
    if port in _RESERVED:
        return False
    fd = os.open(_PORTS_DIR / f"{port}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with socket.socket() as s:
            s.bind(("127.0.0.1", port))            # in use by something that does not reserve?
    except OSError:
        os.close(fd)
        return False
    _RESERVED[port] = fd
    return True


def _release(port: int) -> None:
    os.close(_RESERVED.pop(port))


def reserve_ports(n: int = 1) -> list[int]:
    """``n`` consecutive loopback ports for processes the test starts (a web server's ``--port``,
    a lab's consoles from a first port on), held for this run.

    They are outside the kernel's ephemeral range (no bind(0), no outgoing connection gets one),
    bindable now, and each locked in a file under the temporary folder for as long as this process
    lives: another test process reserving ports never receives them.
    """
    _PORTS_DIR.mkdir(exist_ok=True)
    ports = _reservable()
    with _RESERVE_LOCK:
        for _ in range(2000):
            first = random.randrange(ports.start, ports.stop - n + 1)
            got: list[int] = []
            for port in range(first, first + n):
                if not _reserve(port):
                    break
                got.append(port)
            if len(got) == n:
                return got
            for port in got:
                _release(port)
    raise RuntimeError(f"no {n} consecutive loopback ports left to reserve")


def reserve_port() -> int:
    """One port of :func:`reserve_ports`."""
    return reserve_ports(1)[0]


def free_port() -> int:
    """A port for a process the test starts: :func:`reserve_port` (the name older tests use)."""
    return reserve_port()


def listening_ports(pid: int) -> set[int]:
    """The TCP ports process ``pid`` listens on (Linux: its socket descriptors in ``/proc``)."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    except OSError:
        return set()
    ports = set()
    for table in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 9 and cols[3] == "0A" and cols[9] in inodes:      # 0A: LISTEN
                ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def peer_locator(session) -> str:
    """The endpoint an in-process session listening on ``tcp/127.0.0.1:0`` was given (its admin
    space; open it with ``settings={"adminspace/enabled": True}``, as :func:`peer` does)."""
    zid = str(session.zid())
    for mode in ("peer", "router"):
        for reply in session.get(f"@/{zid}/{mode}", timeout=5.0):
            if reply.ok is not None:
                for loc in json.loads(reply.ok.payload.to_bytes()).get("locators", ()):
                    if loc.startswith("tcp/127.0.0.1:"):
                        return loc
    raise RuntimeError("the session reports no loopback listener")


@contextlib.contextmanager
def peer(mode: str = "peer"):
    """An in-process Zenoh session listening on a loopback port it keeps: ``(session, endpoint)``."""
    with open_session(mode, listen=["tcp/127.0.0.1:0"], settings={"adminspace/enabled": True}) as s:
        yield s, peer_locator(s)


@contextlib.contextmanager
def pair():
    """Two in-process sessions: a :func:`peer` and a client connected to it, ``(peer, client,
    endpoint)``; a bus with no router process (the ``zenoh_pair`` fixture, or a module's own)."""
    with peer() as (listener, endpoint), open_session("client", connect=[endpoint]) as client:
        yield listener, client, endpoint


_DATA: list[str] = []


def test_data_dir() -> str:
    """The lab data folder of this test run (tests never use the user's own ``~/.local/share/helilab``)."""
    if not _DATA:
        import tempfile

        _DATA.append(os.environ.get("HELILAB_DATA") or tempfile.mkdtemp(prefix="helilab-test-data-"))
    return _DATA[0]


def helilab(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HELILAB_DATA": test_data_dir()}
    return subprocess.Popen([sys.executable, "-m", "backend.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for(cond, timeout: float = 20.0, what: str = "condition") -> None:
    """Poll ``cond()`` until true; a timeout fails with ``what``."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.1)


def router(*args: str, endpoint: str | None = None, timeout: float = 30.0) -> tuple[subprocess.Popen, str]:
    """Start ``helilab router`` on loopback and wait until it listens: ``(process, endpoint)``.

    Without ``endpoint`` the router listens on port 0 and the endpoint is the port its own
    listening socket holds, so no other process can take the port between choosing and binding.
    """
    proc = helilab("router", "--listen", endpoint or "tcp/127.0.0.1:0", *args)
    want = int(endpoint.rsplit(":", 1)[1]) if endpoint else None
    got: list[int] = []

    def listening() -> bool:
        if proc.poll() is not None:
            raise RuntimeError(f"the router exited: {proc.stdout.read() if proc.stdout else ''}")
        ports = listening_ports(proc.pid)
        got[:] = sorted(p for p in ports if want is None or p == want)
        return bool(got)

    try:
        wait_for(listening, timeout, f"the router on {endpoint or 'a port of its own'}")
    except BaseException:
        stop(proc)
        raise
    return proc, endpoint or f"tcp/127.0.0.1:{got[0]}"


class Output:
    """A process's output lines (stdout, with stderr merged), read as they come and never waited
    for without a limit: :meth:`until` fails with the tail when the limit passes or the output ends."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc, self.lines, self._part = proc, [], b""

    def text(self) -> str:
        return "".join(self.lines)

    def until(self, done, timeout: float = 60.0, what: str = "a line") -> None:
        """Read lines until ``done(lines)``; ``what`` names it in the failure."""
        import select

        fd, deadline = self.proc.stdout.fileno(), time.monotonic() + timeout
        while not done(self.lines):
            left = deadline - time.monotonic()
            ready = select.select([fd], [], [], max(0.0, left))[0] if left > 0 else []
            data = os.read(fd, 65536) if ready else b""
            if not data:
                why = "the output ended" if ready else f"{timeout:g} s passed"
                raise AssertionError(f"{why} before {what}:\n" + "".join(self.lines[-40:]))
            *whole, self._part = (self._part + data).split(b"\n")
            self.lines += [ln.decode(errors="replace") + "\n" for ln in whole]


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> str:
    """Stop a process (``sig``, then SIGKILL after ``timeout``) and return what it printed.

    The output is read for at most a few seconds: a grandchild still holding the pipe (a
    console a killed parent left behind) must not hang the test run.
    """
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if not proc.stdout:
        return ""
    import select

    chunks, deadline = [], time.monotonic() + 5.0
    fd = proc.stdout.fileno()
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        data = os.read(fd, 65536)
        if not data:
            break
        chunks.append(data)
    return b"".join(chunks).decode(errors="replace")


class Client:
    """A test's own Zenoh session: collects a rig's telemetry, status and events.

    With the lab's access file (``lab_config``) it signs in to the router as ``identity`` (the
    console's by default, so it may put commands) and follows the rig's lease: commands,
    configuration changes and calibration steps it sends carry the lease's epoch and its key
    (made from the lab file's lease secret, which the test holds), as the operator's console's
    do (the key of the epoch a test gives, if it gives one).
    """

    def __init__(self, endpoint: str, rig: str = "default", telemetry: bool = True,
                 lab_config: str | Path | None = None, identity: str = "console") -> None:
        self.rig = rig
        auth, self.lease_secret = None, ""
        if lab_config is not None:
            from backend.access.acl import LabAccess

            access = LabAccess.load(lab_config)
            auth, self.lease_secret = access.credentials(identity), access.lease_secret
        self._cm = open_session("client", connect=[endpoint], auth=auth)
        self.session = self._cm.__enter__()
        self.lease: dict = {}
        self.telemetry: deque = deque(maxlen=20000)
        self.status: deque = deque(maxlen=1000)
        self.events: deque = deque(maxlen=1000)
        self.health: deque = deque(maxlen=100)
        self.lock = threading.Lock()
        s = self.session
        self._subs = [
            s.declare_subscriber(keys.RigKeys(rig).status, lambda x: self.status.append(json.loads(x.payload.to_bytes()))),
            s.declare_subscriber(keys.RigKeys(rig).event, lambda x: self.events.append(json.loads(x.payload.to_bytes()))),
            s.declare_subscriber(keys.RigKeys(rig).health, lambda x: self.health.append(json.loads(x.payload.to_bytes()))),
        ]
        self._subs.append(s.declare_subscriber(keys.RigKeys(rig).key("access/lease"),
                                               lambda x: setattr(self, "lease", json.loads(x.payload.to_bytes()))))
        if telemetry:
            self._subs.append(s.declare_subscriber(keys.RigKeys(rig).telemetry, lambda x: self.telemetry.append(
                (time.monotonic(), unpack_telemetry(x.payload.to_bytes())))))

    def _with_epoch(self, key: str, obj: dict) -> dict:
        from backend.bus.commands import lease_key

        commands = "/cmd/" in key or key.endswith(("/record/cmd", "/config/set")) or \
            (key.endswith("/calibration") and obj.get("do", "state") != "state")
        if not commands or not self.lease or "lease" in obj:
            return obj
        epoch = obj.get("epoch", self.lease["epoch"])          # a test's own epoch gets that epoch's key
        if isinstance(epoch, bool) or not isinstance(epoch, int):
            return obj
        return {**obj, "epoch": epoch, "lease": lease_key(self.lease_secret, self.rig, epoch)}

    def put(self, key: str, obj: dict | bytes) -> None:
        self.session.put(key, obj if isinstance(obj, bytes) else to_json(self._with_epoch(key, obj)))

    def query(self, key: str, payload: dict | bytes | None = None, timeout: float = 5.0) -> tuple[bool, dict]:
        data = payload if isinstance(payload, (bytes, type(None))) else to_json(self._with_epoch(key, payload))
        for reply in self.session.get(key, payload=data, timeout=timeout):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            return False, json.loads(reply.err.payload.to_bytes())
        raise TimeoutError(f"no reply on {key}")

    def wait_alive(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in self.session.liveliness().get(keys.RigKeys(self.rig).alive, timeout=1.0)):
                if self.telemetry or self.health:
                    return
            time.sleep(0.2)
        raise TimeoutError(f"rig {self.rig!r} did not come alive")

    def latest(self):
        return self.telemetry[-1][1]

    def hold(self, key: str, obj: dict, seconds: float, rate_hz: float = 50.0) -> None:
        """Send a command repeatedly (heartbeats keep the deadman quiet)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.put(key, obj)
            time.sleep(1.0 / rate_hz)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._cm.__exit__(None, None, None)


class Lab:
    """Router + backend (+ optional I/O plant) on a fresh loopback port, and a client."""

    def __init__(self, plant: str = "sim", extra: tuple[str, ...] = (), alive_timeout: float = 120.0) -> None:
        self.router, self.endpoint = router()
        self.plant_proc = helilab("plant", "--connect", self.endpoint) if plant == "zenoh" else None
        self.backend = helilab("backend", "--connect", self.endpoint, "--plant", plant, *extra)
        self.client = Client(self.endpoint)
        try:
            self.client.wait_alive(alive_timeout)     # a backend's start: seconds, minutes on a loaded machine
        except TimeoutError:
            self.close()
            raise

    def close(self) -> dict[str, str]:
        self.client.close()
        out = {"backend": stop(self.backend)}
        if self.plant_proc is not None:
            out["plant"] = stop(self.plant_proc)
        out["router"] = stop(self.router)
        return out
