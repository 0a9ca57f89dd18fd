"""A lobby's replays without a browser: who may watch one, the idle clock that ends it, the slot
pool (claims, one replay a user, all busy, the lobby's own file names, reaping and stopping real
child processes), and a replay console that asks the lab rig's lease authority for sign-ins and
nobody for leases."""

from __future__ import annotations

import os
import stat
import sys
import time
import types

import pytest

from app.console.consoles import Consoles
from app.console.link import RigLink
from app.lobby.main import replay_slot
from app.lobby.replays import ReplaySettings, ReplaySlots, replay_argv
from app.web.roles import Account
from app.web.watchers import IdleClock, may_watch, refusal_html
from tests.labproc import free_port, wait_for

OWNER = Account("sam", "student", "g1", "tok-s")
OTHER = Account("sue", "student", "g1", "tok-u")
TA = Account("tess", "ta", "", "tok-t")
ADMIN = Account("root", "admin", "", "tok-r")


@pytest.mark.parametrize("account,allowed", [(OWNER, True), (OTHER, False), (TA, True), (ADMIN, True), (None, False)])
def test_only_the_owner_and_staff_may_watch_a_replay(account, allowed):
    assert may_watch(account, "sam") is allowed


def test_a_console_for_no_one_in_particular_admits_everyone():
    assert may_watch(OTHER, None) and may_watch(None, None)


def test_the_refusal_names_the_owner_escaped():
    assert "this replay belongs to sam" in refusal_html("sam")
    out = refusal_html("<b>x</b>")
    assert "<b>x</b>" not in out and "&lt;b&gt;x&lt;/b&gt;" in out


def test_the_idle_clock_counts_from_the_start_and_from_the_last_page_leaving():
    clock = IdleClock(120.0, now=0.0)
    assert not clock.expired(0, 119.0) and clock.expired(0, 120.0)       # started with nobody
    clock = IdleClock(120.0, now=0.0)
    assert not clock.expired(1, 100.0) and not clock.expired(2, 500.0)   # watched: never
    assert not clock.expired(0, 619.0) and clock.expired(0, 620.0)       # 120 s after the last left
    with pytest.raises(ValueError):
        IdleClock(0.0)


def test_only_a_page_in_the_console_counts_as_watching_and_a_replays_consoles_report_no_browsers():
    consoles = Consoles(leases=False)
    for i in range(3):
        consoles.connected(i)
    assert consoles.watching() == 0               # at the sign-in form: keeps no replay running
    gone = []
    consoles.refuse(2, [types.SimpleNamespace(remove=lambda: gone.append(2))])
    consoles.unrefuse(2)
    assert gone == [2] and consoles.watching() == 0

    reports = []
    page = types.SimpleNamespace(account=OWNER, link=types.SimpleNamespace(
        report=lambda do, body: reports.append(do), ask=lambda do, **kw: reports.append(do)))
    assert consoles.add(2, page) and consoles.watching() == 1
    assert not consoles.add(7, page) and consoles.watching() == 1     # a page that left while it signed in
    consoles.report_browsers(page)
    consoles.report_browsers(page, wait=True)
    consoles.report_operator_browsers({"state": "leased", "operator": "sam", "queue": []})
    assert reports == []
    consoles.pop(2, gone=True)
    assert consoles.watching() == 0


class _Now:
    """A pool that runs what it is given at once."""

    def submit(self, fn, *args):
        fn(*args)


@pytest.mark.parametrize("reply, ended", [
    ({"ok": True, "user": {"name": "sam", "role": "student"}}, False),
    ({"ok": False, "error": {"code": "token", "message": "signed out or expired"}}, True),
    ({"ok": False, "error": {"code": "timeout", "message": "the lease authority did not answer"}}, False),
])
def test_a_replays_browsers_sessions_are_asked_again_and_an_ended_one_goes_back_to_the_form(reply, ended):
    asked, expired = [], []
    link = types.SimpleNamespace(signin=lambda body: asked.append(body) or reply)
    consoles = Consoles(leases=False)
    consoles.connected(1)
    page = types.SimpleNamespace(account=OWNER, closed=False,
                                 link=types.SimpleNamespace(on_expired=lambda: expired.append(1)))
    consoles.add(1, page)
    consoles.recheck_sessions(link, _Now())
    assert asked == [{"resume": OWNER.token, "client": "replay console"}]
    assert expired == ([1] if ended else [])     # a lease authority that did not answer ends nothing


class Asked:
    """The part of a Zenoh session a RigLink uses: its queries are recorded (and time out)."""

    def __init__(self) -> None:
        self.asked: list[str] = []

    def declare_publisher(self, key, **_):
        return self

    def declare_subscriber(self, key, callback):
        return self

    def get(self, key, payload=None, timeout=None):
        self.asked.append(str(key))
        return []


def test_a_replay_console_signs_in_at_the_lab_rig_and_asks_nobody_for_leases():
    bus = Asked()
    link = RigLink(bus, "replay-slot1", signin_rig="rig1")
    link.signin({"resume": "t"})
    reply = link.request("tok", "browsers", count=1)
    assert bus.asked == ["helilab/rig1/access/signin"]
    assert not reply["ok"] and reply["error"]["code"] == "replay"
    live = RigLink(Asked(), "rig1")
    live.signin({"resume": "t"})
    live.request("tok", "join")
    assert live.session.asked == ["helilab/rig1/access/signin", "helilab/rig1/access/request"]


def sleeper(argv):
    """A stand-in for ``helilab replay``: a real child process that runs until SIGINT."""
    import subprocess

    sleeper.argvs.append(argv)
    # it takes SIGINT as helilab replay does, even when started from a shell that ignores it
    return subprocess.Popen([sys.executable, "-c", "import signal, time\n"
                             "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
                             "while True: time.sleep(0.05)"])


@pytest.fixture
def pool(tmp_path):
    sleeper.argvs = []
    slots = ReplaySlots([(9101, "http://127.0.0.1:9101"), (9102, "http://127.0.0.1:9102")], tmp_path / "replays",
                        ReplaySettings(("tcp/127.0.0.1:7447",), "/lab/lab-access.json", idle_s=120.0), launch=sleeper)
    yield slots
    slots.close()


def test_slots_are_claimed_until_all_are_busy_and_freed_on_release(pool):
    a, b = pool.claim("ann"), pool.claim("bob")
    assert a and b and {a[0].number, b[0].number} == {1, 2} and not a[2]
    assert pool.claim("cid") is None                        # all busy: the user is told so
    pool.release(*b[:2])
    c = pool.claim("cid")
    assert c is not None and c[0] is b[0] and c[1] == b[1] + 1
    pool.release(*b[:2])                                    # a stale claim frees nothing
    assert pool.busy() == 2


def test_a_replay_is_written_under_the_lobbys_own_name_and_started_for_its_owner_only(pool):
    slot, gen, _ = pool.claim("ann")
    assert pool.start(slot, gen, "rig1", b"\x89MCAP0\r\n")
    path = pool.folder / "rig1-slot1.mcap"
    assert slot.file == path and path.read_bytes() == b"\x89MCAP0\r\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    argv = sleeper.argvs[-1]
    at = {argv[i]: argv[i + 1] for i in range(len(argv) - 1) if argv[i].startswith("--")}
    assert argv[argv.index("replay") + 1] == str(path) and "--paused" in argv
    assert at["--name"] == "replay-slot1" and at["--port"] == "9101" and at["--viewer"] == "ann"
    assert at["--sign-in-at"] == "rig1" and at["--idle-exit"] == "120"
    assert at["--connect"] == "tcp/127.0.0.1:7447" and at["--lab-config"] == "/lab/lab-access.json"
    assert pool.running(slot, gen)
    for hostile in ("../rig1", "rig1/x", "Rig1"):           # a rig name is never a path
        s2, g2, _ = pool.claim("bob")
        with pytest.raises(ValueError):
            pool.start(s2, g2, hostile, b"x")
        pool.release(s2, g2)
    assert sorted(p.name for p in pool.folder.iterdir()) == ["rig1-slot1.mcap"]


def test_a_users_second_replay_replaces_their_first(pool):
    slot, gen, _ = pool.claim("ann")
    pool.start(slot, gen, "rig1", b"one")
    first = slot.proc
    again = pool.claim("ann")
    assert again is not None and again[0] is slot and again[2]           # the same slot, replaced
    assert first.poll() is not None and not (pool.folder / "rig1-slot1.mcap").exists()
    assert not pool.running(slot, gen) and pool.busy() == 1


def test_a_replay_that_ended_frees_its_slot_and_file_and_the_lobby_stopping_ends_them_all(pool):
    a, b = pool.claim("ann"), pool.claim("bob")
    pool.start(a[0], a[1], "rig1", b"a")
    pool.start(b[0], b[1], "rig2", b"b")
    a[0].proc.send_signal(2)                                # its console was left alone: it exits
    a[0].proc.wait(10)
    assert [s.number for s in pool.reap()] == [1]
    assert pool.busy() == 1 and not (pool.folder / "rig1-slot1.mcap").exists()
    proc = b[0].proc
    pool.close()
    assert proc.poll() is not None and pool.busy() == 0 and list(pool.folder.iterdir()) == []


def test_a_replay_is_ready_once_its_console_serves_and_not_when_it_dies(tmp_path):
    import subprocess

    port = free_port()
    serve = lambda argv: subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"],
                                          cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pool = ReplaySlots([(port, f"http://127.0.0.1:{port}")], tmp_path / "r", ReplaySettings((), None), launch=serve)
    try:
        slot, gen, _ = pool.claim("ann")
        pool.start(slot, gen, "rig1", b"x")
        assert pool.wait_ready(slot, gen, timeout=30)
    finally:
        pool.close()
    dies = ReplaySlots([(port, "http://x")], tmp_path / "d", ReplaySettings((), None),
                       launch=lambda argv: subprocess.Popen([sys.executable, "-c", "pass"]))
    slot, gen, _ = dies.claim("ann")
    dies.start(slot, gen, "rig1", b"x")
    t0 = time.monotonic()
    assert not dies.wait_ready(slot, gen, timeout=30) and time.monotonic() - t0 < 10
    dies.close()


def test_files_a_killed_lobby_left_are_cleared_and_nothing_else(tmp_path):
    folder = tmp_path / "replays"
    folder.mkdir()
    (folder / "rig1-slot2.mcap").write_bytes(b"old")
    (folder / "notes.txt").write_text("kept")
    ReplaySlots([(9101, "http://h:9101")], folder, ReplaySettings((), None))
    assert sorted(os.listdir(folder)) == ["notes.txt"]


def test_the_argv_a_replay_slot_is_given_is_checked():
    import argparse

    assert replay_slot("8083=http://127.0.0.1:8083") == (8083, "http://127.0.0.1:8083")
    for bad in ("8083", "x=http://h", "0=http://h", "70000=http://h", "8083=ftp://h", '8083=http://h"><script>'):
        with pytest.raises(argparse.ArgumentTypeError):
            replay_slot(bad)


def test_a_replays_command_line_carries_its_viewer_and_its_sign_in():
    from app.lobby.replays import Slot

    argv = replay_argv(Slot(3, 9000, "u"), "/r/f.mcap", "ann", "rig2", ReplaySettings((), None, "0.0.0.0", 30.0))
    assert argv[1:3] == ["-m", "backend.cli"] and "--lab-config" not in argv and "--connect" not in argv
    assert argv[argv.index("--host") + 1] == "0.0.0.0" and argv[argv.index("--idle-exit") + 1] == "30"
    with pytest.raises(ValueError):
        replay_argv(Slot(3, 9000, "u"), "/r/f.mcap", "ann", "../x", ReplaySettings((), None))


def test_a_users_replay_starts_one_at_a_time_off_the_lobbys_pool_and_a_failure_is_logged(pool, caplog):
    import threading

    release, ran = threading.Event(), []

    def slow(label):
        ran.append(label)
        release.wait(10)

    assert pool.submit("ann", slow, "a")
    wait_for(lambda: ran == ["a"], 5, "the first start running")
    assert not pool.submit("ann", slow, "b")            # ann's first start still runs: refused
    assert pool.submit("bob", lambda: ran.append("bob"))  # another user's is not held back
    wait_for(lambda: "bob" in ran, 5, "bob's start")
    release.set()
    wait_for(lambda: pool.submit("ann", lambda: 1 / 0), 5, "ann's next start accepted")
    wait_for(lambda: "replay start of ann failed" in caplog.text, 5, "the failure logged")
