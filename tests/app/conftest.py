"""What the console's tests share: Debian's Chromium through Playwright, one ``helilab up`` for the
package on free loopback ports (with its sign-in, leases and access control, and a user who
flies), reset after each test that used it, a console with public origins on it, pages at desktop
and phone sizes that sign in, and a bus spy.

Tiers (``tests/tiers.py``): the lab requests ``bus_tier``, the browser ``browser_tier``, so
without Chromium only the browser tests fail (saying what to install) and the rest of the
package runs under ``-m unit``."""

from __future__ import annotations

import contextlib
import json
import re
import os
import shutil
import signal
import threading
import time
import urllib.parse
from collections import deque
from pathlib import Path

import subprocess
import sys

import pytest

from app.web.signin import TOKEN_KEY
from backend.bus import keys
from tests.labproc import ROOT, Client, free_port, helilab, stop, wait_for

CHROMIUM = os.environ.get("HELILAB_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = ROOT / "test-artifacts"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
DESKTOP = {"width": 1280, "height": 800}
PHONE = {"viewport": {"width": 390, "height": 844}, "has_touch": True, "is_mobile": True}
PILOT, PILOT_PASSWORD = "pilot", "pilot-test-password"      # the lab's admin in the shared lab

SHARED_RIG = keys.RigKeys("default")
CALIB_RIG = "calibtest"                 # a second rig on the shared lab's router: the wizard's (test_calibrate.py)


def _playwright():
    """Playwright's sync API, imported by the browser tests only (the test extra installs it)."""
    try:
        import playwright.sync_api as api
    except ImportError:
        pytest.fail("this test needs playwright: install the test extra (pip install -e '.[test]')", pytrace=False)
    return api


class BusSpy:
    """A test's own subscriber to keys the console writes: every payload with its arrival time."""

    def __init__(self, client: Client, *suffixes: str) -> None:
        self.got: dict[str, deque] = {s: deque(maxlen=20000) for s in suffixes}
        self._subs = [client.session.declare_subscriber(
            f"{keys.ROOT}/{client.rig}/{s}", lambda x, s=s: self.got[s].append(
                (time.monotonic(), json.loads(x.payload.to_bytes())))) for s in suffixes]

    def since(self, suffix: str, t0: float) -> list[dict]:
        return [m for t, m in list(self.got[suffix]) if t >= t0]

    def wait(self, suffix: str, cond, t0: float, timeout: float = 5.0) -> tuple[float, dict]:
        """(arrival time, payload) of the first message since ``t0`` that satisfies ``cond``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, m in list(self.got[suffix]):
                if t >= t0 and cond(m):
                    return t, m
            time.sleep(0.02)
        raise AssertionError(f"no {suffix} message as expected within {timeout} s; last: "
                             f"{list(self.got[suffix])[-3:]}")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def add_user(data: Path, name: str, role: str, password: str, group: str = "") -> None:
    """``helilab users add`` against the lab's database in ``data`` (before or while the lab runs)."""
    data.mkdir(parents=True, exist_ok=True)
    res = subprocess.run([sys.executable, "-m", "backend.cli", "users", "add", name, "--role", role, "--group", group,
                          "--password-stdin", "--lab-db", str(data / "lab.db")], input=password + "\n",
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr


def _listening(endpoint: str) -> bool:
    import socket

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as sock:
        return sock.connect_ex((host, int(port))) == 0


class Lab:
    """``helilab up`` on free ports with its data in ``data`` (a user ``pilot``, admin, made first),
    a client on its router signed in as the console, and the console's URL. ``extra``: more
    ``helilab up`` arguments (shorter slots and grace periods)."""

    def __init__(self, recordings: Path, *extra: str, data: Path | None = None, rigs: tuple[str, ...] = ()) -> None:
        self.endpoint, self.port = f"tcp/127.0.0.1:{free_port()}", free_port()
        self.recordings = recordings
        self.data = data or recordings.parent / f"{recordings.name}-data"
        add_user(self.data, PILOT, "admin", PILOT_PASSWORD)
        if rigs:      # more rigs on its router (their own backends, started by a test): in the lab file first
            from backend.access.acl import LabAccess

            LabAccess.create(self.data / "lab-access.json", ("default", *rigs))
        self.proc = helilab("up", "--port", str(self.port), "--listen", self.endpoint, "--recordings", str(recordings),
                            "--data", str(self.data), "--foxglove-port", str(free_port()), *extra)
        # every part of the lab logs into this one pipe: read it all along, or a full pipe would
        # stop each part at its next log line
        self.lines: list[str] = []
        self._reader = read_lines(self.proc, self.lines)
        self.lab_config = self.data / "lab-access.json"
        try:
            # deadlines for a loaded machine, where a part's imports alone can take a minute
            wait_for(self.lab_config.exists, 60, "the lab access file")
            wait_for(lambda: _listening(self.endpoint), 150, "the lab's router")
            self.client = Client(self.endpoint, lab_config=self.lab_config)
            self.client.wait_alive(150)      # the backend designs everything first: slow on a busy machine
            self.initial = self.config(timeout=120)["config"]    # its queryable comes just after the loop
        except Exception as exc:
            raise AssertionError(f"{exc}; helilab up said:\n{self._stop()[-4000:]}") from None
        self.url = f"http://127.0.0.1:{self.port}"
        self.spy = BusSpy(self.client, "cmd/joystick", "cmd/manoeuvre", "cmd/kill", "cmd/arm")

    def config(self, timeout: float = 30.0) -> dict:
        """The rig's configuration service's reply: version, configuration, design."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                return self.client.query(SHARED_RIG.config, None, timeout=10)[1]
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def reset(self) -> None:
        """The rig as the lab started: disarmed (a kill, as the lab's own tests send it), the
        wizard's results forgotten, and the configuration (mode, weights, estimator) of the start
        applied again if a test changed it. The lease stays with ``pilot``, who flies every test."""
        if self.client.status and self.client.status[-1].get("armed"):
            self.client.put(SHARED_RIG.kill, {})
            wait_for(lambda: not self.client.status[-1].get("armed"), 10, "the shared rig disarmed")
        epoch = {"epoch": self.client.lease["epoch"]} if self.client.lease.get("epoch") is not None else {}
        steps = self.client.query(SHARED_RIG.calibration, {}, timeout=30)[1]["state"]["steps"]
        if any(steps.values()):
            ok, reply = self.client.query(SHARED_RIG.calibration, {"do": "reset", **epoch}, timeout=30)
            assert ok, f"the shared rig's calibration was not reset: {reply}"
        if self.config()["config"] != self.initial:
            ok, reply = self.client.query(SHARED_RIG.config_set, {"set": self.initial}, timeout=60)
            assert ok, f"the shared rig's configuration was not restored: {reply}"

    def _stop(self) -> str:
        """Ctrl-C to ``helilab up`` (it stops its parts, motors at 0 V first); all it said."""
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(10)                # the pipe ends once the last part has exited
        return "".join(self.lines)

    def log_tail(self, n: int = 80) -> str:
        """The last ``n`` lines the lab's parts logged (a failing test's report shows them)."""
        return "".join(self.lines[-n:])

    def close(self) -> str:
        self.spy.close()
        self.client.close()
        return self._stop()


# package scope: Playwright's sync API keeps an asyncio loop running while it is open, which
# later packages' asyncio clients (the Foxglove tests) must not find
@pytest.fixture(scope="package")
def lab(tmp_path_factory, bus_tier):
    # leases that outlast the test run (no slot end, idle limit or grace period after the user's
    # last page closed): the shared lab's tests fly as one user, page after page
    lb = Lab(tmp_path_factory.mktemp("recordings"), "--slot", "1400", "--idle", "86000", "--grace", "86000",
             rigs=(CALIB_RIG,))
    yield lb
    log = lb.close()
    # a part that stopped (helilab up then stops the rest) or a traceback fails the run with its log
    assert "a part stopped" not in log and "Traceback" not in log, log[-6000:]


@pytest.fixture(autouse=True)
def _shared_lab_reset(request: pytest.FixtureRequest):
    """After each test on the shared lab, the rig as the lab started (:meth:`Lab.reset`): the
    package's tests pass in any order."""
    if "lab" not in request.fixturenames:
        yield
        return
    lb = request.getfixturevalue("lab")
    yield
    lb.reset()


class PublicConsole:
    """One more ``helilab ui`` on the shared lab (sign-in, the lab's rig) that also answers to
    public origins, as behind a proxy: ``https://heli.example.org`` (test_origin.py) and
    ``https://localhost:<https_port>``, where test_proxy.py puts Caddy in front of it."""

    PUBLIC = "https://heli.example.org"

    def __init__(self, lab: Lab) -> None:
        self.port, self.https_port = free_port(), free_port()
        self.proc = helilab("ui", "--rig", "default", "--connect", lab.endpoint, "--lab-config", str(lab.lab_config),
                            "--sign-in", "--port", str(self.port), "--public-origin", self.PUBLIC,
                            "--public-origin", f"https://localhost:{self.https_port}")
        self.lines: list[str] = []
        read_lines(self.proc, self.lines)
        try:
            wait_for(lambda: serving(self.port) or self.proc.poll() is not None, 180, "the public console")
        except TimeoutError:
            raise AssertionError(f"the public console did not serve: {self.close()[-2000:]}") from None
        assert self.proc.poll() is None, "".join(self.lines)[-2000:]

    def close(self) -> str:
        stop(self.proc, timeout=15)
        return "".join(self.lines)


@pytest.fixture(scope="package")
def public_console(lab):
    con = PublicConsole(lab)
    yield con
    log = con.close()
    assert "Traceback" not in log, log[-3000:]


def serving(port: int) -> bool:
    """Whether a console answers an HTTP request on ``port`` (a bare TCP probe would log a failed
    handshake)."""
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


@contextlib.contextmanager
def chromium(path: str | None = None):
    """Debian's Chromium under Playwright, launched as every browser test launches it; no
    Chromium at ``path`` (the ``browser_tier`` fixture's) fails the test saying what to install."""
    path = path or CHROMIUM
    if not Path(path).exists():
        pytest.fail(f"no Chromium at {path}: install Debian's chromium package (.ci/run installs it)", pytrace=False)
    with _playwright().sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="package")
def browser(browser_tier):
    with chromium(browser_tier) as b:
        yield b


# (console URL, user) -> the browser storage of a page that signed in there: later pages of the
# same user start with it and resume the session as a reload does (each sign-in hashes the
# password at its production cost, seconds on a loaded machine; test_signin.py tests the form)
_SIGNED_IN: dict[tuple[str, str], dict] = {}


def new_page(browser, **context):
    """A page in a new browser context that closes the toolkit's software-WebGL notice whenever it
    stands over something about to be clicked, as a person would (Playwright's locator handler:
    checked before every action and its retries, so a notice shown late on a loaded machine never
    swallows a click)."""
    pg = browser.new_context(**context).new_page()
    pg.add_locator_handler(pg.locator("#webgl-software-rendering"), _close_notice)
    return pg


def _close_notice(notice) -> None:
    try:
        notice.locator(".mantine-Notification-closeButton").click(timeout=30000)
    except _playwright().Error:
        pass             # it went by itself, or is leaving: Playwright waits until it is hidden


def _session_at(url: str, user: str, session_of: str | None) -> dict | None:
    """The browser storage that resumes ``user``'s session at ``url``: of this user's last page
    there, else (``session_of``: another console of the same lab) of their last page at that one."""
    state = _SIGNED_IN.get((url, user))
    if state is not None or session_of is None or (session_of, user) not in _SIGNED_IN:
        return state
    stored = [item for o in _SIGNED_IN[(session_of, user)].get("origins", []) for item in o.get("localStorage", [])
              if item["name"] == TOKEN_KEY]
    origin = "{0.scheme}://{0.netloc}".format(urllib.parse.urlsplit(url))
    return {"cookies": [], "origins": [{"origin": origin, "localStorage": stored}]} if stored else None


def open_console(browser, url: str, user: str = PILOT, password: str = PILOT_PASSWORD, take: bool = True,
                 fresh: bool = False, session_of: str | None = None, **kw):
    """A new page on the console, loaded: signed in as ``user`` (where the console asks; with the
    session of this user's last page here, or at the console ``session_of`` of the same lab, unless
    ``fresh``), holding the rig's lease (``take``: it joins the queue and waits for its turn),
    canvas, panel and the first status drawn."""
    state = None if fresh else _session_at(url, user, session_of)
    pg = new_page(browser, **({"viewport": DESKTOP} | kw | ({"storage_state": state} if state else {})))
    pg.goto(url)
    form = pg.get_by_role("button", name="Sign in")
    status = pg.locator(".helilab-status").first
    wait_until(lambda: form.count() > 0 or status.count() > 0, 120, "the sign-in form or the console")
    signed = False
    if not status.count():
        sign_in(pg, user, password)
        signed = True
    pg.wait_for_selector("canvas", state="attached", timeout=60000)
    status.wait_for(timeout=90000)            # a loaded machine builds the panel slowly after a sign-in
    if signed and not fresh:
        _SIGNED_IN[(url, user)] = pg.context.storage_state()
    close_notices(pg)
    if take:
        take_lease(pg)
    pg.wait_for_timeout(800)
    return pg


def text_box(pg, label: str):
    """The text input labelled exactly ``label``."""
    return pg.locator(f'div:has(> div > * > label[for="{_label(pg, label, 0).get_attribute("for")}"]) input').first


def sign_in(pg, user: str, password: str, invite: str = "", enter: bool = False) -> None:
    """Fill the sign-in form and send it: with its button, or (``enter``) with Enter in the last box
    filled, as on a page so small that a notice may cover the button."""
    last = text_box(pg, "Invite" if invite else "Password")
    if invite:
        last.fill(invite)
    else:
        text_box(pg, "Name").fill(user)
        last.fill(password)
    pg.wait_for_timeout(300)                  # the last keystroke reaches the console first
    if enter:
        last.press("Enter")
    else:
        pg.get_by_role("button", name="Sign in").click()


def take_lease(pg, timeout: float = 90.0) -> None:
    """Join the rig's queue unless this user flies already, and wait until it does (Arm shown);
    a console without sign-in or a replay (no queue) is left as it is."""
    arm, join = pg.get_by_role("button", name="Arm", exact=True), pg.get_by_role("button", name="Join queue")
    wait_until(lambda: arm.count() or join.count() or pg.get_by_text("REPLAY").count(), 20, "the console's controls")
    if arm.count() and arm.first.is_visible():
        return
    if join.count() and join.first.is_visible():
        close_notices(pg, 500)
        click(pg, join.first)                 # past the WebGL notice, which a loaded machine shows late
        wait_until(lambda: arm.count() and arm.first.is_visible(), timeout, "the lease (Arm shown)", step=0.2)


def close_notices(pg, wait_ms: int = 2000) -> None:
    """Dismiss the toolkit's software-WebGL notice, which covers the corner of the view (and any
    other notice open then), as a person would: with its close button. A closed notice slides out
    for about half a second; it is waited for, not clicked again (a click on a leaving notice
    waits for it to stand still)."""
    deadline = time.monotonic() + wait_ms / 1000
    while time.monotonic() < deadline:
        buttons = pg.locator(".mantine-Notification-closeButton")
        if buttons.count():
            for i in reversed(range(buttons.count())):
                try:
                    buttons.nth(i).click(timeout=1000)
                except _playwright().Error:
                    pass         # it went by itself, or the page is too busy: it only covers a corner
            try:
                pg.locator(".mantine-Notification-root").first.wait_for(state="detached", timeout=2000)
            except _playwright().Error:
                pass
            if not pg.locator("#webgl-software-rendering").count():
                return
        pg.wait_for_timeout(100)


def click(pg, loc, tries: int = 4, timeout_ms: int = 15000) -> None:
    """Click ``loc`` as a person would when a notice covers it: close the notice, click again. On
    a loaded machine the toolkit's WebGL notice can come long after the page was drawn."""
    for i in range(tries):
        try:
            loc.click(timeout=timeout_ms)
            return
        except _playwright().Error:
            if i == tries - 1:
                raise
            close_notices(pg, 3000)


def _label(pg, label: str, nth: int):
    return pg.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).nth(nth)


def slider_thumb(pg, label: str, nth: int = 0):
    """The thumb of the ``nth`` slider labelled exactly ``label``."""
    return pg.locator(f'[id="{_label(pg, label, nth).get_attribute("for")}"] [role=slider]')


def number_box(pg, label: str, nth: int = 0):
    """The number box of the ``nth`` control labelled exactly ``label``."""
    i = _label(pg, label, nth).get_attribute("for")
    return pg.locator(f'input[id="{i}"], [id="{i}"] input').first


@pytest.fixture(scope="module")
def page(browser, lab):                  # the browser first: without Chromium no lab is started
    pg = open_console(browser, lab.url)
    yield pg
    pg.context.close()


def keep_shot(png: bytes, name: str) -> None:
    """A screenshot for the docs: into ``test-artifacts/`` on every run, over ``docs/NAME`` only when
    asked (``HELILAB_UPDATE_DOCS=1``), so a test run never changes the checkout."""
    if os.environ.get("HELILAB_UPDATE_DOCS") == "1":
        (ROOT / "docs" / name).write_bytes(png)
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / name).write_bytes(png)


def wait_until(cond, timeout: float = 10.0, what: str = "condition", step: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(step)


def read_lines(proc, into: list[str]) -> threading.Thread:
    """Collect a process's output lines in a thread (so a test can wait for one)."""
    def run() -> None:
        for line in proc.stdout:
            into.append(line)
    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


class RawPage:
    """A page as the console's websocket sees it, without a browser: every message the console
    sends it (decoded from viser's wire format), and GUI messages of its own making, as a forged
    page would send them."""

    def __init__(self, url: str) -> None:
        import msgspec
        import viser
        import zstandard
        from websockets.sync.client import connect

        self._decode, self._dctx = msgspec.msgpack.decode, zstandard.ZstdDecompressor()
        self._encode = msgspec.msgpack.encode
        self.ws = connect(url.replace("http://", "ws://"), origin=url, subprotocols=[f"viser-v{viser.__version__}"],
                          open_timeout=10, max_size=None)
        self.messages: list[dict] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        # a page counts as connected from its first camera message, as a browser's
        self.send("ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0), position=(2.0, -2.0, 1.2), fov=1.3, near=0.01,
                  far=100.0, image_height=800, image_width=1280, look_at=(0.0, 0.0, 0.3), up_direction=(0.0, 0.0, 1.0))

    def _read(self) -> None:
        while True:
            try:
                raw = self.ws.recv()
            except Exception:
                return
            if isinstance(raw, str):
                continue
            size = int.from_bytes(raw[8:16], "little")
            inner = self._decode(self._dctx.decompress(raw[16:16 + size]))
            with self._lock:
                self.messages.extend(m for m in inner.get("messages", []) if isinstance(m, dict))

    def types(self) -> set[str]:
        with self._lock:
            return {str(m.get("type")) for m in self.messages}

    def find(self, type_: str, label: str) -> dict | None:
        """The last ``type_`` message whose props' label is ``label`` (a GUI element's creation)."""
        with self._lock:
            for m in reversed(self.messages):
                if m.get("type") == type_ and (m.get("props") or {}).get("label") == label:
                    return m
        return None

    def send(self, type_: str, **fields) -> None:
        self.ws.send(self._encode({"type": type_, **fields}))

    def set_value(self, uuid: str, value) -> None:
        """What a page sends when a person edits a value or clicks a button (``True``)."""
        self.send("GuiUpdateMessage", uuid=uuid, updates={"value": value})

    def sign_in(self, user: str, password: str, timeout: float = 30.0) -> None:
        wait_until(lambda: self.find("GuiButtonMessage", "Sign in") is not None, timeout, "the sign-in form")
        self.set_value(self.find("GuiTextMessage", "Name")["uuid"], user)
        self.set_value(self.find("GuiTextMessage", "Password")["uuid"], password)
        time.sleep(0.2)
        self.set_value(self.find("GuiButtonMessage", "Sign in")["uuid"], True)
        wait_until(lambda: self.find("GuiButtonMessage", "Sign out") is not None, timeout, "the console after sign-in")

    def close(self) -> None:
        self.ws.close()
