"""The replay service's slot pool without a bus: claims, one replay a user, all busy, the service's
own file names, reaping and stopping real child processes (a stand-in for ``helilab replay``), a
console that serves or dies, a user's starts one at a time, and a replay's command line."""

from __future__ import annotations

import os
import stat
import sys
import time

import pytest

from backend.replays.pool import ReplaySettings, ReplaySlots, Slot, replay_argv
from tests.labproc import free_port, wait_for


def replay_args(argv: list[str]):
    """``argv`` (a ``helilab replay`` child's) as helilab's own parser reads it."""
    from backend.cli.main import build_parser

    return build_parser().parse_args(argv[argv.index("replay"):])


def sleeper(argv):
    """A stand-in for ``helilab replay``: a real child process that runs until SIGINT."""
    import subprocess

    sleeper.argvs.append(argv)
    # it takes SIGINT as helilab replay does, even when started from a shell that ignores it; it
    # is handed over once it does (on a busy machine a signal sent before then would be lost)
    proc = subprocess.Popen([sys.executable, "-c", "import signal, sys, time\n"
                             "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
                             "print('ready', flush=True)\n"
                             "while True: time.sleep(0.05)"], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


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


def test_a_replay_is_written_under_the_services_own_name_and_started_for_its_owner_only(pool):
    slot, gen, _ = pool.claim("ann")
    assert pool.start(slot, gen, "rig1", b"\x89MCAP0\r\n")
    path = pool.folder / "rig1-slot1.mcap"
    assert slot.file == path and path.read_bytes() == b"\x89MCAP0\r\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    argv = sleeper.argvs[-1]
    at = {argv[i]: argv[i + 1] for i in range(len(argv) - 1) if argv[i].startswith("--")}
    assert argv[argv.index("replay") + 1] == str(path)
    assert not replay_args(argv).play                       # it waits at 0 for its viewer's Play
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


def test_a_replay_that_ended_frees_its_slot_and_file_and_the_service_stopping_ends_them_all(pool):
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


def test_files_a_killed_service_left_are_cleared_and_nothing_else(tmp_path):
    folder = tmp_path / "replays"
    folder.mkdir()
    (folder / "rig1-slot2.mcap").write_bytes(b"old")
    (folder / "notes.txt").write_text("kept")
    ReplaySlots([(9101, "http://h:9101")], folder, ReplaySettings((), None))
    assert sorted(os.listdir(folder)) == ["notes.txt"]


def test_a_replays_command_line_carries_its_viewer_and_its_sign_in():
    argv = replay_argv(Slot(3, 9000, "u"), "/r/f.mcap", "ann", "rig2", ReplaySettings((), None, "0.0.0.0", 30.0))
    assert argv[1:3] == ["-m", "backend.cli"] and "--lab-config" not in argv and "--connect" not in argv
    assert argv[argv.index("--host") + 1] == "0.0.0.0" and argv[argv.index("--idle-exit") + 1] == "30"
    with pytest.raises(ValueError):
        replay_argv(Slot(3, 9000, "u"), "/r/f.mcap", "ann", "../x", ReplaySettings((), None))


def test_a_users_replay_starts_one_at_a_time_and_a_failure_is_logged(pool, caplog):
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


def test_only_the_holder_of_a_claim_stops_it_and_the_table_says_who_holds_what(pool):
    slot, gen, _ = pool.claim("ann")
    pool.start(slot, gen, "rig1", b"a")
    proc = slot.proc
    assert pool.table() == [{"slot": 1, "url": "http://127.0.0.1:9101", "owner": "ann", "claim": gen},
                            {"slot": 2, "url": "http://127.0.0.1:9102", "owner": "", "claim": 0}]
    for number, claim, who in ((1, gen, "bob"), (1, gen + 1, "ann"), (2, 0, "ann"), (0, gen, "ann"), (9, gen, "ann")):
        assert not pool.stop(number, claim, who)          # another's, stale, free or no such slot
    assert proc.poll() is None and pool.busy() == 1
    assert pool.stop(1, gen, "ann")
    assert proc.poll() is not None and pool.busy() == 0 and not (pool.folder / "rig1-slot1.mcap").exists()
    assert not pool.stop(1, gen, "ann")                   # stopped already
