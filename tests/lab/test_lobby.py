"""The lobby in Chromium, on ``helilab lab up --rigs 2 --proxy-port P``: every page through Caddy, the
lab's one address. A page that never signs in gets nothing of the rigs; a student signs in, sees both
cards live and joins a queue from a card, downloads the session they flew; a phone-sized touch page
shows the cards; a TA's Kill all kills both rigs on the bus, and the TA's row buttons act on one rig;
a card's Open console comes up signed in (one sign-in for the lab); a rig whose backend stops says
offline within 2 s; the student replays the session in a console of its own, signed in already,
which another student may not watch, and signing out in the lobby ends the session there too."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import time
from collections import deque

import pytest

from backend.access.acl import LabAccess
from backend.access.rights import lease_key
from backend.bus.keys import RigKeys
from backend.bus.session import open_session
from tests.app.conftest import (DESKTOP, PHONE, RawPage, add_user, chromium, keep_shot, new_page, read_lines, sign_in,
                                wait_until)
from tests import tiers
from tests.labproc import ask, reserve_port, reserve_ports, helilab, stop, wait_for

RIGS = ["rig1", "rig2"]
STUDENT, TA, PASSWORD = "sam", "tess", "lobby-test-password"
OTHER = "sue"                   # another student of the same group


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    tiers.need_tool("caddy", "caddy")              # the lab's one address
    data = tmp_path_factory.mktemp("lobby-lab")
    add_user(data, STUDENT, "student", PASSWORD, group="g1")
    add_user(data, TA, "ta", PASSWORD)
    add_user(data, OTHER, "student", PASSWORD, group="g1")
    ep, lobby, proxy = f"tcp/127.0.0.1:{reserve_port()}", reserve_port(), reserve_port()
    consoles = reserve_ports(len(RIGS) + 2)[0]      # the rigs' consoles, then the replay slots
    proc = helilab("lab", "up", "--rigs", str(len(RIGS)), "--data", str(data), "--listen", ep,
                   "--lobby-port", str(lobby), "--console-port", str(consoles), "--proxy-port", str(proxy))
    said: list[str] = []
    read_lines(proc, said)       # every part logs into this pipe: read it all along, or a full pipe stops them
    try:
        wait_for(lambda: (data / "lab-access.json").exists() or proc.poll() is not None, 60, "the access file")
        port = int(ep.rsplit(":", 1)[1])
        wait_for(lambda: socket.socket().connect_ex(("127.0.0.1", port)) == 0 or proc.poll() is not None, 90,
                 "the lab router")
        assert proc.poll() is None, "".join(said)[-4000:]
        access = LabAccess.load(data / "lab-access.json")
        got: dict[str, deque] = {}
        with open_session("client", connect=[ep], auth=access.credentials("observer")) as s:
            subs = []
            for rig in RIGS:
                k = RigKeys(rig)
                for name, key in (("kill", k.kill), ("event", k.access_event), ("lease", k.access_lease)):
                    q = got.setdefault(f"{rig}/{name}", deque(maxlen=5000))
                    subs.append(s.declare_subscriber(key, lambda x, q=q: q.append(
                        (time.monotonic(), json.loads(x.payload.to_bytes())))))
            # every page through Caddy, the lab's one address: the lobby at /, the consoles at /rig/R/,
            # the replay slots at /replay/N/ (each bound to its own port behind it)
            one = f"http://127.0.0.1:{proxy}"
            yield {"proc": proc, "data": data, "ep_port": port, "url": f"{one}/", "bus": got, "proxy": proxy,
                   "consoles": {r: f"{one}/rig/{r}/" for r in RIGS}, "replay": f"{one}/replay/1/", "log": said}
            for sub in subs:
                sub.undeclare()
    finally:
        if proc.poll() is None:
            stop(proc, timeout=40)
    # the lab stopping ended its replays (the replay service stops them): their consoles gone, their files deleted; Caddy too
    assert not _serving(f"http://127.0.0.1:{consoles + len(RIGS)}")
    assert not list((data / "replays").glob("*.mcap"))
    wait_for(lambda: socket.socket().connect_ex(("127.0.0.1", proxy)) != 0, 10, "Caddy to stop with the lab")


@pytest.fixture(scope="module")
def browser(browser_tier):
    with chromium() as b:
        yield b


def lobby_page(browser, url: str, user: str, **context):
    pg = new_page(browser, **({"viewport": DESKTOP} | context))
    pg.goto(url)
    wait_until(lambda: pg.get_by_role("button", name="Sign in").count() > 0, 120, "the sign-in form")
    sign_in(pg, user, PASSWORD)
    wait_until(lambda: pg.locator(".helilab-card").count() == len(RIGS), 60, "a card per rig")
    return pg


def state_of(pg, rig: str) -> str:
    card = pg.locator(f'.helilab-card[data-rig="{rig}"] .helilab-rig-state')
    return card.first.get_attribute("data-state") if card.count() else ""


@pytest.fixture(scope="module")
def student(lab, browser):
    pg = lobby_page(browser, lab["url"], STUDENT)
    yield pg
    pg.context.close()


def test_a_page_that_never_signs_in_receives_no_rig_state(lab):
    wait_for(lambda: _serving(lab["url"]), 120, "the lobby")
    raw = RawPage(lab["url"].rstrip("/"))
    try:
        wait_until(lambda: raw.find("GuiButtonMessage", "Sign in") is not None, 60, "the sign-in form")
        time.sleep(3.0)                 # a few of the lobby's frames go by
        with raw._lock:
            text = json.dumps([m for m in raw.messages], default=str)
    finally:
        raw.close()
    assert "helilab-card" not in text and "Join queue" not in text
    assert not any(r in text for r in RIGS), "a rig's name reached a page that has not signed in"


def test_the_lab_prints_its_one_address(lab):
    wait_for(lambda: f"the lobby (every rig, sign in) at {lab['url']}" in "".join(lab["log"]), 120, "the lobby's line")
    wait_for(lambda: all(f"rig {r}: console at {lab['consoles'][r]}" in "".join(lab["log"]) for r in RIGS), 120,
             "every console's line")


def stored(pg) -> tuple[str | None, str | None]:
    """The page's stored session: (its localStorage key, the token). The toolkit prefixes the console's
    key (``helilab-session``) with its own name, which is its business: the key is found by its end."""
    return tuple(pg.evaluate("() => { const k = Object.keys(localStorage).find(k => k.endsWith('helilab-session'));"
                             " return [k ?? null, k ? localStorage.getItem(k) : null]; }"))


def opened_without_a_form(pg, timeout: float = 120.0) -> None:
    """Wait for the console's status on ``pg``; the sign-in form must never have shown meanwhile."""
    form, status = pg.get_by_role("button", name="Sign in"), pg.locator(".helilab-status").first
    deadline, saw_form = time.monotonic() + timeout, False
    while not status.count() and time.monotonic() < deadline:
        saw_form = saw_form or form.count() > 0
        time.sleep(0.05)
    assert status.count(), "the console's status was not drawn"
    assert not saw_form and form.count() == 0, "the console asked for a sign-in the lobby had made"


def _serving(url: str) -> bool:
    from backend.launch.processes import serving

    return serving(url)


def test_a_student_sees_every_rig_live_and_joins_a_queue_from_its_card(lab, student):
    wait_until(lambda: all(state_of(student, r) == "free" for r in RIGS), 240, "both rigs online and free",
               step=0.25)
    assert student.locator(".helilab-card svg.helilab-pose line").count() >= 3 * len(RIGS)   # the pose sketches
    link = student.locator('.helilab-card[data-rig="rig1"] a.helilab-console-link')
    assert link.get_attribute("href") == lab["consoles"]["rig1"]
    assert student.get_by_role("button", name="KILL ALL").count() == 0        # no TA overview for a student
    keep_shot(student.screenshot(), "lobby.png")                               # the docs' picture of the lobby
    student.get_by_role("button", name="Join queue").first.click()
    t0 = time.monotonic() - 1.0
    wait_for(lambda: any(m.get("operator") == STUDENT for t, m in lab["bus"]["rig1/lease"] if t > t0), 15,
             "rig1's lease to the student")
    wait_until(lambda: state_of(student, "rig1") == "leased", 10, "rig1's card to show the lease")
    # the student then has rig1's console open (as its console reports it, over the bus): the lease
    # is claimed and lasts into the next test, which records under it
    access = LabAccess.load(lab["data"] / "lab-access.json")
    with open_session("client", connect=[_endpoint(lab)], auth=access.credentials("console")) as s:
        k = RigKeys("rig1")
        me = ask(s, k.key("access/signin"), {"name": STUDENT, "password": PASSWORD, "client": "console"})
        assert ask(s, k.key("access/request"), {"token": me["token"], "do": "browsers", "count": 1})["ok"]
    assert "operator: you" in student.locator('.helilab-card[data-rig="rig1"]').inner_text()
    student.get_by_text("the rig is yours: open its console within a minute").wait_for(timeout=10000)
    # the filters: "mine" leaves rig1's card only, "free" rig2's only
    student.get_by_role("button", name="Mine").click()
    wait_until(lambda: not student.locator('.helilab-card[data-rig="rig2"]').is_visible(), 5, "rig2 filtered out")
    assert student.locator('.helilab-card[data-rig="rig1"]').is_visible()
    student.get_by_role("button", name="Free").click()
    wait_until(lambda: not student.locator('.helilab-card[data-rig="rig1"]').is_visible(), 5, "rig1 filtered out")
    student.get_by_role("button", name="All").click()
    wait_until(lambda: student.locator('.helilab-card[data-rig="rig1"]').is_visible(), 5, "every card again")


def test_the_students_recordings_from_the_lab_index_download_as_mcap_csv_and_mat(lab, student):
    """rig1 is the student's (the test above): a session recorded under that lease is theirs to download."""
    access = LabAccess.load(lab["data"] / "lab-access.json")
    k = RigKeys("rig1")
    status: list[dict] = []
    with open_session("client", connect=[_endpoint(lab)], auth=access.credentials("console")) as s:
        sub = s.declare_subscriber(k.record_status, lambda x: status.append(json.loads(x.payload.to_bytes())))
        wait_for(lambda: status, 30, "rig1's recorder")
        # the recorder takes record/cmd under the current lease only: the student's, from the bus
        epoch = [m for _, m in list(lab["bus"]["rig1/lease"]) if m.get("operator") == STUDENT][-1]["epoch"]
        signed = {"epoch": epoch, "lease": lease_key(access.lease_secret, "rig1", epoch)}   # the student's console's
        s.put(k.record_cmd, json.dumps({"start": True, **signed}).encode())
        wait_for(lambda: status[-1]["recording"], 15, "recording")
        file = status[-1]["file"]
        # a short flight, so that its replay moves: armed, the stick held up and to the side
        s.put(k.arm, json.dumps(signed).encode())
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            s.put(k.joystick, json.dumps({"x": 0.3, "y": -0.8, "held": True, **signed}).encode())
            time.sleep(0.02)
        s.put(k.record_cmd, json.dumps({"stop": True, **signed}).encode())
        wait_for(lambda: not status[-1]["recording"], 15, "stopped")
        sub.undeclare()
    student.get_by_text("Recordings", exact=True).first.click()
    listed = student.get_by_text("1 recording(s) made under your leases")

    def refreshed() -> bool:
        student.get_by_role("button", name="Refresh recordings").click()
        student.wait_for_timeout(1000)
        return listed.count() > 0

    wait_until(refreshed, 30, "the session in the student's list", step=0.5)
    for fmt, magic in (("MCAP", b"\x89MCAP"), ("CSV", b"PK"), ("MAT", b"MATLAB")):
        with student.expect_download(timeout=120000) as dl:
            student.get_by_role("button", name=fmt, exact=True).click()
        assert dl.value.suggested_filename == file[:-5] + {"MCAP": ".mcap", "CSV": ".zip", "MAT": ".mat"}[fmt]
        assert open(dl.value.path(), "rb").read(len(magic)) == magic, fmt


def _endpoint(lab) -> str:
    return "tcp/127.0.0.1:" + str(lab["ep_port"])


def test_a_phone_sized_touch_page_shows_the_cards(lab, browser):
    pg = lobby_page(browser, lab["url"], STUDENT, **PHONE)
    try:
        wait_until(lambda: all(state_of(pg, r) in ("free", "leased") for r in RIGS), 60, "live cards")
        for rig in RIGS:
            boxes: list = []                # a card redrawn as its rig moves is a new element: look again
            wait_until(lambda: boxes.append(pg.locator(f'.helilab-card[data-rig="{rig}"]').bounding_box())
                       or boxes[-1] is not None, 10, f"{rig}'s card on the phone")
            box = boxes[-1]
            assert box is not None and box["width"] > 150 and box["x"] >= 0 and box["x"] + box["width"] <= 390 + 1
        pg.get_by_role("button", name="Join queue").nth(1).tap()                 # a thumb joins rig2's queue
        wait_until(lambda: state_of(pg, "rig2") == "leased", 15, "rig2 leased from the phone")
    finally:
        pg.context.close()


@pytest.fixture(scope="module")
def ta(lab, browser):
    pg = lobby_page(browser, lab["url"], TA)
    yield pg
    pg.context.close()


def row_button(pg, rig: str, name: str):
    """The ``name`` button in ``rig``'s row of the TA overview (every row has the same buttons)."""
    label = pg.locator("label").filter(has_text=re.compile(f"^{re.escape(rig)} lease$"))
    button = pg.get_by_role("button", name=name, exact=True)
    return pg.locator("div").filter(has=label).filter(has=button).last.get_by_role("button", name=name, exact=True)


def lease_of(lab, rig: str) -> dict:
    return lab["bus"][f"{rig}/lease"][-1][1]


def test_the_tas_kill_all_kills_every_rig(lab, ta):
    pg = ta
    overview = pg.locator(".helilab-overview")
    wait_until(lambda: overview.count() and all(overview.locator(f'tr[data-rig="{r}"]').count() for r in RIGS),
               30, "the TA overview")
    keep_shot(pg.screenshot(), "lobby-ta.png")                                  # the docs' TA overview
    t0 = time.monotonic()
    pg.get_by_role("button", name="KILL ALL").click()
    bus = lab["bus"]
    for rig in RIGS:
        wait_for(lambda rig=rig: any(t > t0 for t, _ in bus[f"{rig}/kill"]), 10, f"cmd/kill on {rig}")
        wait_for(lambda rig=rig: any(t > t0 and m.get("action") == "killed" and m.get("user") == TA
                                     for t, m in bus[f"{rig}/event"]), 10, f"{rig}'s audit entry")
    # the audit trail shows the kills live
    wait_until(lambda: pg.locator(".helilab-audit").filter(has_text="killed").count() > 0, 10,
               "the kills in the audit trail")
    wait_until(lambda: "killed" in overview.inner_text(), 10, "the latched kill in the overview")


def test_the_tas_buttons_for_one_rig_extend_hand_over_kill_and_end_that_rig_only(lab, ta, student):
    assert lease_of(lab, "rig1")["operator"] == STUDENT                 # the student's, from the card
    other = lease_of(lab, "rig2")
    left = lease_of(lab, "rig1")["time_left_s"]
    row_button(ta, "rig1", "Extend 5 min").click()
    wait_for(lambda: lease_of(lab, "rig1")["time_left_s"] > left + 200, 10, "rig1's lease extended by 5 min")
    row_button(ta, "rig1", "Hand to next").click()
    ta.get_by_text("rig1: nobody is queued").wait_for(timeout=10000)
    t0 = time.monotonic()
    row_button(ta, "rig2", "Kill").click()
    wait_for(lambda: any(t > t0 for t, _ in lab["bus"]["rig2/kill"]), 10, "cmd/kill on rig2")
    time.sleep(1.0)
    assert not any(t > t0 for t, _ in lab["bus"]["rig1/kill"]), "rig2's Kill reached rig1"
    row_button(ta, "rig1", "End").click()
    wait_for(lambda: lease_of(lab, "rig1")["state"] != "leased", 10, "rig1's lease ended")
    assert lease_of(lab, "rig1")["ended_why"] == f"ended by {TA}"
    after = lease_of(lab, "rig2")                                       # the other rig's lease untouched
    assert (after["state"], after["operator"], after["epoch"]) == (other["state"], other["operator"], other["epoch"])
    wait_until(lambda: state_of(student, "rig1") != "leased", 20, "the student's card following")


def _backend_of(parent: int, rig: str) -> int:
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"backend" in argv and any(a.endswith(f"{rig}.toml".encode()) for a in argv):
            return int(pid)
    raise AssertionError(f"no backend process of {rig} under {parent}")


def test_a_cards_open_console_comes_up_signed_in_at_the_labs_one_address(lab, student):
    """One origin, one sign-in: rig2's card links to its console under the proxy, which opens (a new
    tab) signed in as the student, with the controls of rig2's operator; no sign-in form."""
    if lease_of(lab, "rig2").get("operator") != STUDENT or lease_of(lab, "rig2").get("state") != "leased":
        student.get_by_role("button", name="Join queue").nth(1).click()          # rig2's card
    wait_until(lambda: state_of(student, "rig2") == "leased", 15, "rig2 the student's")
    link = student.locator('.helilab-card[data-rig="rig2"] a.helilab-console-link')
    assert link.get_attribute("href") == lab["consoles"]["rig2"] and link.get_attribute("target") == "_blank"
    with student.context.expect_page() as opened:
        link.click()
    console = opened.value
    try:
        assert console.url == lab["consoles"]["rig2"]                           # the lab's one origin
        opened_without_a_form(console)
        lease = console.locator(".helilab-lease").first
        wait_until(lambda: lease.count() and "flown by you" in lease.inner_text(), 20, "the student's lease")
        arm = console.get_by_role("button", name="Arm", exact=True)
        wait_until(lambda: arm.count() and arm.first.is_visible(), 20, "the operator's controls")
        key, token = stored(console)
        assert token and stored(student) == (key, token)          # one origin, one storage, one session
    finally:
        console.close()


def test_a_rig_whose_backend_stops_says_offline_within_2_s(lab, student):
    wait_until(lambda: state_of(student, "rig2") not in ("", "offline", "silent"), 30, "rig2 online")
    pid = _backend_of(lab["proc"].pid, "rig2")
    t0 = time.monotonic()
    os.kill(pid, signal.SIGINT)        # the backend the lab started, stopped as Ctrl-C would
    wait_until(lambda: state_of(student, "rig2") in ("offline", "silent"), 10, "rig2's card offline", step=0.05)
    took = time.monotonic() - t0
    assert took <= 2.0, f"rig2 shown offline only after {took:.2f} s"
    assert state_of(student, "rig1") not in ("offline", "silent")


def test_the_student_replays_their_session_from_the_lobby_and_nobody_else_may_watch_it(lab, student, browser):
    """The session the student flew (the recordings test), replayed last (its seconds would bring the
    student's lease in the TA tests near its idle limit): Replay in the lobby, its console's link once
    it serves, the student signs in there and plays it; another student signing in there is told
    whose it is."""
    student.get_by_role("button", name="Replay", exact=True).click()
    link = student.locator("a.helilab-replay-link")
    wait_until(lambda: link.count() > 0, 120, "the replay console's link", step=0.25)
    assert link.get_attribute("href") == lab["replay"] and link.get_attribute("target") == "_blank"
    assert student.get_by_text("the replay is ready").count() > 0
    with student.context.expect_page() as opened:
        link.click()
    rp = opened.value
    try:
        opened_without_a_form(rp)                        # the lab's one address: the lobby's sign-in holds
        rp.get_by_text("REPLAY paused").first.wait_for(timeout=60000)       # at its start, waiting for Play
        assert rp.locator("label").filter(has_text=re.compile(r"^Time \[s\]$")).count() == 1
        for absent in ("Arm", "KILL", "Join queue", "Take off"):
            assert rp.get_by_role("button", name=absent, exact=True).count() == 0, absent
        status = rp.locator(".helilab-status").first
        play = rp.get_by_role("button", name="Play", exact=True)
        play.click()
        rp.get_by_text(re.compile("REPLAY (playing|ended)")).first.wait_for(timeout=30000)
        seen: set[str] = set()

        def moving() -> bool:                 # the plots' latest values change as the recording plays
            if "REPLAY ended" in status.inner_text():
                play.click()                  # Play at the end plays it again
            seen.add(" | ".join(rp.locator(".helilab-latest").all_inner_texts()))
            return len({v for v in seen if "latest" in v}) >= 3

        wait_until(moving, 30, "the replayed telemetry moving in the plots", step=0.2)
        key, token = stored(rp)
        assert token and stored(student) == (key, token)
        # signing out in the lobby ends the session in the replay's console too (it asks every 5 s)
        student.get_by_role("button", name="Sign out").click()
        rp.get_by_text("your session ended: sign in again").wait_for(timeout=30000)
        assert rp.locator(".helilab-status").count() == 0 and stored(rp) == (None, None)
    finally:
        rp.close()
    wait_until(lambda: student.get_by_role("button", name="Sign in").count() > 0, 60, "the lobby's sign-in again")
    assert student.locator(".helilab-card").count() == 0
    student.evaluate("([k, v]) => localStorage.setItem(k, v)", [key, token])     # ended, not only forgotten
    student.reload()
    student.get_by_text("your session ended: sign in again").wait_for(timeout=60000)
    assert student.locator(".helilab-card").count() == 0
    other = new_page(browser, viewport=DESKTOP)
    try:
        other.goto(lab["replay"])
        wait_until(lambda: other.get_by_role("button", name="Sign in").count() > 0, 60, "the sign-in form")
        sign_in(other, OTHER, PASSWORD)
        other.get_by_text(f"this replay belongs to {STUDENT}").wait_for(timeout=30000)
        other.wait_for_timeout(500)                               # a few of the console's frames go by
        assert other.locator(".helilab-status").count() == 0 and other.locator(".helilab-latest").count() == 0
        assert other.get_by_role("button", name="Play", exact=True).count() == 0
    finally:
        other.context.close()
