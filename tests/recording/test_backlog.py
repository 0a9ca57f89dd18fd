"""What waits for the recorder's writer is bounded: a flooded key is dropped beyond its backlog,
the other keys keep their room, and the bytes waiting have a ceiling (counts of retained items,
with the writer held still, not a timed test)."""

from __future__ import annotations

import threading

import pytest

from backend.bus.keys import RigKeys
from backend.recording import writer
from backend.recording.reader import ScanReport, scan
from backend.recording.writer import KEY_BACKLOG, McapRecorder

K = RigKeys("default")
STICK = b'{"x": 0.1, "y": 0.0, "held": true}'


class Held:
    """A derivation that holds the writer thread in its first message until released."""

    def __init__(self) -> None:
        self.entered, self.release = threading.Event(), threading.Event()

    def __call__(self, key: str, payload: bytes, log_ns: int):
        self.entered.set()
        assert self.release.wait(30)
        return ()


@pytest.fixture
def held(tmp_path):
    hold = Held()
    rec = McapRecorder(tmp_path / "flood.mcap", "default", {"rig": "default"}, derive=hold, live=True)
    rec.put(K.status, b'{"faults": []}')            # the writer takes it and stays in the derivation
    assert hold.entered.wait(10)
    yield rec, hold
    hold.release.set()
    rec.close()


def test_a_flooded_key_keeps_its_backlog_and_the_other_keys_their_room(held, tmp_path):
    rec, hold = held
    flood = 3 * KEY_BACKLOG
    for _ in range(flood):
        rec.put(K.joystick, STICK)
    for _ in range(10):
        rec.put(K.status, b'{"faults": []}')
    assert rec.backlog == (KEY_BACKLOG + 10, KEY_BACKLOG * len(STICK) + 10 * 14)
    assert rec.dropped == flood - KEY_BACKLOG
    assert rec.drops.snapshot() == {K.joystick: flood - KEY_BACKLOG}
    hold.release.set()
    rec.close()
    assert rec.backlog == (0, 0)
    topics = [r.topic for r in scan(tmp_path / "flood.mcap", ScanReport())]
    assert topics.count(K.joystick) == KEY_BACKLOG and topics.count(K.status) == 11


def test_the_bytes_waiting_have_a_ceiling(held, monkeypatch):
    rec, _ = held
    monkeypatch.setattr(writer, "BACKLOG_BYTES", 3 * 2**20)
    frame = bytes(2**20)
    for _ in range(10):
        rec.put(K.camera_image, frame)
    assert rec.backlog == (3, 3 * 2**20) and rec.dropped == 7


def test_keys_beyond_the_ceiling_of_keys_waiting_are_dropped(held):
    rec, _ = held
    for i in range(writer.MAX_KEYS + 5):
        rec.put(K.key(f"x{i}"), b"{}")
    assert rec.backlog[0] == writer.MAX_KEYS and rec.dropped == 5


def test_an_offline_recorder_waits_for_room_and_drops_nothing(tmp_path):
    hold = Held()
    rec = McapRecorder(tmp_path / "offline.mcap", "default", {"rig": "default"}, derive=hold)
    rec.put(K.status, b'{"faults": []}')
    assert hold.entered.wait(10)
    n = KEY_BACKLOG + 100
    done = threading.Event()
    putter = threading.Thread(target=lambda: ([rec.put(K.telemetry, b"t") for _ in range(n)], done.set()))
    putter.start()
    try:
        assert not done.wait(1.0)                         # it waits: the key's backlog is full
        assert rec.backlog[0] == KEY_BACKLOG and rec.dropped == 0
    finally:
        hold.release.set()
        putter.join(30)
    rec.close()
    topics = [r.topic for r in scan(tmp_path / "offline.mcap", ScanReport())]
    assert topics.count(K.telemetry) == n and rec.dropped == 0
