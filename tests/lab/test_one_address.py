"""One address for the lab, in Chromium: ``helilab lab up --rigs 2 --proxy-port P`` puts Caddy in front of
the lobby and both consoles; a student signs in once at the lobby, joins rig2's queue, presses its card's
Open console and the console comes up signed in as the student (no form), flying rig2; signing out there
ends the session, and the lobby asks for the sign-in again."""

from __future__ import annotations

import signal
import socket
import subprocess
import time

import pytest
from argon2 import PasswordHasher

from backend.access.db import LabDB
from tests.app.conftest import DESKTOP, chromium, read_lines, sign_in, wait_until
from tests.labproc import free_port, helilab, wait_for

RIGS = ["rig1", "rig2"]
STUDENT, PASSWORD = "una", "one-address-password"


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    data = tmp_path_factory.mktemp("one-address-lab")
    db = LabDB(data / "lab.db")          # a student with a cheap hash: the test signs in quickly
    db.add_user(STUDENT, "student", "g1")
    db._db.execute("UPDATE users SET pw_hash = ? WHERE name = ?",
                   (PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1).hash(PASSWORD), STUDENT))
    db.close()
    consoles, proxy = free_port(), free_port()
    proc = helilab("lab", "up", "--rigs", str(len(RIGS)), "--data", str(data),
                   "--listen", f"tcp/127.0.0.1:{free_port()}", "--lobby-port", str(free_port()),
                   "--console-port", str(consoles), "--proxy-port", str(proxy))
    lines: list[str] = []
    reader = read_lines(proc, lines)
    url = f"http://127.0.0.1:{proxy}"
    try:
        wait_for(lambda: any("the lobby (every rig, sign in) at" in ln for ln in lines) or proc.poll() is not None,
                 180, "the lobby through the proxy")
        assert proc.poll() is None, "".join(lines)[-4000:]
        yield {"url": url, "lines": lines, "proxy": proxy}
    finally:
        proc.send_signal(signal.SIGINT)          # Ctrl-C: the lab stops its parts, Caddy with the consoles
        try:
            proc.wait(40)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        reader.join(10)                          # the pipe ends once the last part has exited
    wait_for(lambda: not _listening(proxy), 10, "Caddy to stop with the lab")


def test_the_lab_prints_its_one_address(lab):
    text = "".join(lab["lines"])
    assert f"the lobby (every rig, sign in) at {lab['url']}/" in text
    wait_for(lambda: all(f"rig {r}: console at {lab['url']}/rig/{r}/" in "".join(lab["lines"]) for r in RIGS), 120,
             "every console's line")
    assert _listening(lab["proxy"])


def stored(pg) -> tuple[str | None, str | None]:
    """The page's stored session: (its localStorage key, the token). The toolkit prefixes the console's
    key (``helilab-session``) with its own name, which is its business: the key is found by its end."""
    return tuple(pg.evaluate("() => { const k = Object.keys(localStorage).find(k => k.endsWith('helilab-session'));"
                             " return [k ?? null, k ? localStorage.getItem(k) : null]; }"))


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


def test_one_sign_in_at_the_lobby_opens_every_console_signed_in(lab, browser):
    ctx = browser.new_context(viewport=DESKTOP)
    lobby = ctx.new_page()
    lobby.goto(lab["url"] + "/")
    wait_until(lambda: lobby.get_by_role("button", name="Sign in").count() > 0, 120, "the lobby's sign-in form")
    sign_in(lobby, STUDENT, PASSWORD)
    card = lobby.locator('.helilab-card[data-rig="rig2"]')
    state = card.locator(".helilab-rig-state")
    wait_until(lambda: state.count() and state.first.get_attribute("data-state") == "free", 240,
               "rig2 online and free", step=0.25)
    link = card.locator("a.helilab-console-link")
    assert link.get_attribute("href") == f"{lab['url']}/rig/rig2/"
    lobby.get_by_role("button", name="Join queue").nth(1).click()              # rig2's card
    wait_until(lambda: state.first.get_attribute("data-state") == "leased", 15, "rig2 leased to the student")

    with ctx.expect_page() as opened:
        link.click()
    console = opened.value
    assert console.url == f"{lab['url']}/rig/rig2/"                             # the lab's one origin
    form = console.get_by_role("button", name="Sign in")
    status = console.locator(".helilab-status").first
    deadline, saw_form = time.monotonic() + 120, False
    while not status.count() and time.monotonic() < deadline:
        saw_form = saw_form or form.count() > 0
        time.sleep(0.05)
    assert status.count(), "the console's status was not drawn"
    assert not saw_form and form.count() == 0, "the console asked for a sign-in the lobby had made"
    # the console knows the student: it shows rig2's lease as theirs and gives them the controls
    lease = console.locator(".helilab-lease").first
    wait_until(lambda: lease.count() and "flown by you" in lease.inner_text(), 20, "the student's lease")
    arm = console.get_by_role("button", name="Arm", exact=True)
    wait_until(lambda: arm.count() and arm.first.is_visible(), 20, "the operator's controls")

    key, token = stored(console)
    assert token and stored(lobby) == (key, token)                # one origin, one storage, one session
    console.get_by_role("button", name="Sign out").click()
    console.get_by_text("signed out").wait_for(timeout=15000)
    assert stored(lobby) == (None, None)                          # forgotten for the lobby too
    lobby.reload()
    wait_until(lambda: lobby.get_by_role("button", name="Sign in").count() > 0, 60, "the lobby's sign-in again")
    assert lobby.locator(".helilab-card").count() == 0
    # and ended, not only forgotten: a page that still offers the token is told so
    lobby.evaluate("([k, v]) => localStorage.setItem(k, v)", [key, token])
    lobby.reload()
    lobby.get_by_text("your session ended: sign in again").wait_for(timeout=60000)
    assert lobby.locator(".helilab-card").count() == 0
    ctx.close()
