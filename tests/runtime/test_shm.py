"""The loop's shared memory with its service: rings, records, the intake, in this process."""

import logging
import os
import random
import threading
import time

import pytest

from backend.bus import keys
from backend.bus.commands import Command, LeaseCheck, lease_key
from backend.runtime import intake as intake_mod
from backend.runtime.intake import BURST, CommandIntake
from backend.runtime.link import RingCommands
from backend.runtime.loop import EpochCheck
from backend.runtime.records import (COMMAND, RecordError, pack_command, pack_dropped, pack_rejected,
                                     unpack_command, unpack_dropped, unpack_rejected)
from backend.runtime.shm import Block, Ring, ShmError, block_path, remove_stale
from plant.io.drops import DropCounter

RIG = "shmtest"
log = logging.getLogger(__name__)


def ring(size: int = 4096 + 64) -> Ring:
    return Ring(memoryview(bytearray(size)), 0, size)


@pytest.mark.parametrize("cmd", [
    Command("joystick", "zid:1/alice", 0.25, -1.0, True, epoch=7),
    Command("reference", "", entries={"p_c": 0.1, "edot_c": -0.3}),
    Command("arm", "bob", epoch=0),
    Command("manoeuvre", "carol", name="land", epoch=12),
    Command("kill"),
])
def test_a_command_survives_its_record(cmd):
    assert unpack_command(pack_command(cmd)) == cmd


def test_rejections_and_drops_survive_their_records_and_garbage_does_not_unpack():
    assert unpack_rejected(pack_rejected("joystick", 41, "malformed", "cmd/joystick", "x: bad")) == \
        ("joystick", 41, "malformed", "cmd/joystick", "x: bad")
    assert unpack_dropped(pack_dropped("cmd/arm", 3, "over the rate")) == ("cmd/arm", 3, "over the rate")
    for junk in (b"", b"\x09" * 3, b"\xff" * 40):
        with pytest.raises(RecordError):
            unpack_command(junk)


def test_the_ring_wraps_and_keeps_every_record_in_order():
    r, rng = ring(), random.Random(4)
    sent, got = [], []
    for i in range(5000):
        payload = bytes([i % 251]) * rng.randrange(0, 300)
        if r.put(i % 7, payload):
            sent.append((i % 7, payload))
        if rng.random() < 0.5:
            got += r.take(rng.randrange(1, 6))
    got += r.take(10_000)
    assert len(sent) > 3000 and got == sent and r.pending() == 0


def test_a_full_ring_drops_and_counts_and_never_waits():
    r = ring()
    n = 0
    while r.put(1, b"x" * 100):
        n += 1
    assert 30 < n < 40 and r.dropped == 1
    assert not r.put(1, b"y") or r.put(1, b"y")          # returns at once either way
    assert not r.put(1, b"z" * 3000)                      # larger than half the ring: never fits
    assert len(r.take(1000)) >= n and r.dropped >= 2
    assert r.put(1, b"again")


def test_a_record_whose_writer_died_before_publishing_it_is_never_read():
    buf = bytearray(4096 + 64)
    writer, reader = Ring(memoryview(buf), 0, len(buf)), Ring(memoryview(buf), 0, len(buf))
    assert writer.put(1, b"first")
    tail = writer._tail
    assert writer.put(1, b"second, half written")
    buf[8:16] = tail.to_bytes(8, "little")              # the tail as it was before the second record
    assert reader.take(10) == [(1, b"first")]
    assert reader.take(10) == []


def test_a_damaged_ring_is_counted_skipped_and_used_again():
    buf = bytearray(4096 + 64)
    writer, reader = Ring(memoryview(buf), 0, len(buf)), Ring(memoryview(buf), 0, len(buf))
    writer.put(1, b"good")
    buf[64:68] = (10**6).to_bytes(4, "little")          # its length: beyond the ring
    assert reader.take(10) == [] and reader.corrupt == 1
    assert writer.put(2, b"after") and reader.take(10) == [(2, b"after")]


def test_a_block_left_by_a_crashed_run_is_removed_and_a_foreign_file_refused(tmp_path):
    stale = block_path(RIG, 2**22 + 12345)              # a pid that does not run here
    if os.path.exists(f"/proc/{2**22 + 12345}"):
        pytest.skip("that pid runs here")
    stale.write_bytes(b"left over")
    mine = Block.create(RIG)
    try:
        assert not stale.exists() and mine.path.exists()
        assert remove_stale(RIG) == []                   # this process's own block stays
        theirs = Block.attach(str(mine.path))
        mine.kill()
        mine.epoch = 9
        assert theirs.kills == 1 and theirs.epoch == 9
        with pytest.raises(ShmError, match="second backend"):
            Block.create(RIG)
    finally:
        mine.unlink()
    foreign = tmp_path / "foreign"
    foreign.write_bytes(b"\0" * Block.SIZE)
    with pytest.raises(ShmError, match="not a helilab loop block"):
        Block.attach(str(foreign))
    with pytest.raises(ShmError, match="cannot open"):
        Block.attach(str(tmp_path / "absent"))


def loop_side(block: Block) -> tuple[RingCommands, list, DropCounter]:
    got: list = []
    drops = DropCounter(log)
    source = RingCommands(block, drops)
    return source, got, drops


def drain(source: RingCommands, got: list) -> None:
    source(lambda cmd, key="", count=1: got.append((cmd, key, count)), 10_000)


def test_the_intake_holds_each_sender_to_its_rate_and_the_loop_counts_the_rest(monkeypatch):
    now = [100.0]
    block = Block.in_memory()
    intake = CommandIntake(block, keys.RigKeys(RIG), clock=lambda: now[0])
    source, got, drops = loop_side(block)
    for _ in range(5 * BURST):                            # a flood in one instant
        intake.take("joystick", b'{"x": 0, "y": 0, "held": true}', "flooder")
    intake.take("joystick", b'{"x": 0.5, "y": 0, "held": true}', "alice")
    intake.take("joystick", b'{"x": 2, "y": 0, "held": true}', "alice")       # out of range
    intake.flush()
    drain(source, got)
    senders = [c.sender for c, _, _ in got if isinstance(c, Command)]
    assert senders.count("flooder") == BURST and senders.count("alice") == 1
    assert drops.snapshot()["cmd/joystick"] == 4 * BURST
    rejected = [(c, n) for c, _, n in got if not isinstance(c, Command)]
    assert len(rejected) == 1 and rejected[0][1] == 1 and "outside" in rejected[0][0].error
    now[0] += 1.0                                         # a second later the flooder may send again
    intake.take("joystick", b'{"x": 0, "y": 0, "held": true}', "flooder")
    got.clear()
    drain(source, got)
    assert [c.sender for c, _, _ in got] == ["flooder"]


def test_unknown_command_keys_are_counted_under_one_name_however_many_there_are():
    block = Block.in_memory()
    intake = CommandIntake(block, keys.RigKeys(RIG))
    source, got, _ = loop_side(block)
    for i in range(1000):
        intake.take(f"fly{i}", b"{}", "hostile", f"cmd/fly{i}")
    intake.flush()
    drain(source, got)
    assert [(c.kind, key, n) for c, key, n in got] == [("unknown", "cmd/*", 1000)]
    assert "fly999" in got[0][0].error


def test_the_intake_checks_the_lease_key_and_the_loop_the_epoch():
    block = Block.in_memory()
    secret = "the lab's secret"
    intake = CommandIntake(block, keys.RigKeys(RIG), LeaseCheck(secret, RIG))
    source, got, _ = loop_side(block)
    intake.heard_lease(b'{"state": "leased", "epoch": 4}')
    good = lease_key(secret, RIG, 4).encode()
    intake.take("arm", b'{"epoch": 4, "lease": "' + good + b'"}', "op")
    intake.take("arm", b'{"epoch": 4, "lease": "' + lease_key("a guess", RIG, 4).encode() + b'"}', "thief")
    intake.take("arm", b'{"epoch": 3, "lease": "' + lease_key(secret, RIG, 3).encode() + b'"}', "old")
    intake.flush()
    drain(source, got)
    passed = [c for c, _, _ in got if isinstance(c, Command)]
    refused = [(c, n) for c, _, n in got if not isinstance(c, Command)]
    assert [c.sender for c in passed] == ["op"] and passed[0].epoch == 4 and passed[0].lease is None
    assert refused[0][1] == 2 and refused[0][0].code == "no_lease"
    check = EpochCheck(lambda: block.epoch)               # what the loop compares: the epoch in force
    assert check.refusal(4) == ""
    intake.heard_lease(b'{"state": "leased", "epoch": 5}')  # a hand-over between the two
    assert "lease is 5" in check.refusal(4)


def test_a_kill_passes_whatever_else_arrives_and_a_bad_record_costs_nothing_else():
    block = Block.in_memory()
    intake = CommandIntake(block, keys.RigKeys(RIG))
    source, got, drops = loop_side(block)
    while block.commands.put(COMMAND, pack_command(Command("arm", "filler"))):
        pass                                              # the command ring full
    intake.take("kill", b"not even json")                 # judged: a rejection, counted ...
    intake.take("kill", b"{}")                            # ... a good one adds nothing to the count
    intake.kill()                                         # its own subscriber's: the kill
    source(lambda cmd, key="", count=1: got.append(cmd), 0)    # a budget of nothing: the kill still
    assert got == [Command("kill")]
    block.commands.take(10_000)
    intake.flush()
    got.clear()
    drain(source, got)
    assert [(c.kind, n) for c, _, n in got] == [("kill", 1)] and not isinstance(got[0][0], Command)
    assert block.kills == 1
    block.commands.put(COMMAND, b"\xff" * 5)
    block.commands.put(COMMAND, pack_command(Command("arm", "after")))
    got.clear()
    drain(source, got)
    assert [c.sender for c, _, _ in got] == ["after"]
    assert drops.snapshot()["shm/commands"] == 1 and source.snapshot()["shm/commands"] >= 1


def test_threads_writing_the_intake_at_once_lose_and_double_nothing(monkeypatch):
    monkeypatch.setattr(intake_mod, "RATE_HZ", 1e9)
    monkeypatch.setattr(intake_mod, "BURST", 10**9)
    block = Block.in_memory()
    intake = CommandIntake(block, keys.RigKeys(RIG))
    source, got, _ = loop_side(block)
    n_threads, each = 8, 3000
    stop = threading.Event()

    def loop_reader() -> None:                            # a tick every half millisecond
        while not stop.is_set():
            drain(source, got)
            time.sleep(0.0005)
        drain(source, got)

    def writer(i: int) -> None:
        for j in range(each):
            intake.take("joystick", b'{"x": 0, "y": 0, "held": true, "client": "%d"}' % j, f"w{i}")
            if j % 50 == 0:
                intake.take("joystick", b'{"x": 9}', f"w{i}")
                intake.kill()

    reader = threading.Thread(target=loop_reader)
    reader.start()
    threads = [threading.Thread(target=writer, args=(i,)) for i in range(n_threads)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    while block.commands.pending():                       # the loop has read all: the flush fits
        threading.Event().wait(0.001)
    intake.flush()
    stop.set()
    reader.join()
    commands = [c for c, _, _ in got if isinstance(c, Command) and c.kind == "joystick"]
    rejected = sum(n for c, _, n in got if not isinstance(c, Command))
    assert intake.passed + block.commands.dropped == n_threads * each
    assert len(commands) == intake.passed
    for i in range(n_threads):                            # each writer's commands in its own order
        mine = [int(c.sender.split("/")[1]) for c in commands if c.sender.startswith(f"w{i}/")]
        assert mine == sorted(mine)
    assert rejected == n_threads * (each // 50) and block.kills == n_threads * (each // 50)
