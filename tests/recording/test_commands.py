"""Record and Stop however fast they alternate: each session is its own file.

The recorder's command handling driven in-process: a real :class:`RecorderService` on an
in-process bus, its ``record/cmd`` put by the test at 0.2 s, at 0.05 s and back to back (a Record
while the Stop before it still finalises its file); every file is counted with its sessions.
"""

from __future__ import annotations

import time

import pytest
from mcap.reader import make_reader

from backend.bus.keys import RigKeys
from backend.bus.messages import to_json
from backend.bus.replies import serve
from backend.recording.service import RecorderService
from tests.labproc import peer, wait_for

K = RigKeys("default")


CONFIG_S = 0.15        # how long the configuration service takes to answer a start's question


@pytest.fixture(scope="module")
def session():
    """An in-process bus with a configuration service that answers a start after a while, as a
    busy lab's does: a start takes time, and the commands after it come meanwhile."""
    def config(_body: dict) -> dict:
        time.sleep(CONFIG_S)
        return {"config": {"mode": "lqr"}, "design": {}}

    with peer() as (s, _):
        q = serve(s, K.config, config, "config")
        yield s
        q.undeclare()


def sessions_of(path) -> tuple[int, int, bool]:
    """(``helilab`` records, ``helilab.end`` records, finalised) of one recording."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        names = [m.name for m in reader.iter_metadata()]
        finalised = reader.get_summary() is not None
    return names.count("helilab"), names.count("helilab.end"), finalised


@pytest.mark.parametrize("gap_s, pairs", [(0.2, 2), (0.05, 3), (0.0, 3)], ids=["0.2s", "0.05s", "back-to-back"])
def test_each_record_stop_is_its_own_file_however_fast(session, tmp_path, gap_s, pairs):
    svc = RecorderService(session, "default", tmp_path)
    pub = session.declare_publisher(K.status)
    try:
        time.sleep(0.3)                                  # its subscriptions declared
        for _ in range(pairs):
            for cmd in ({"start": True}, {"stop": True}):
                session.put(K.record_cmd, to_json(cmd))
                pub.put(b'{"faults": []}')               # something to record in each session
                time.sleep(gap_s)
        wait_for(lambda: svc.commands_done == 2 * pairs, 20, "every command carried out")
        assert svc.recorder is None
    finally:
        pub.undeclare()
        svc.close()
    files = sorted(tmp_path.glob("default-*.mcap"))
    assert len(files) == pairs, [f.name for f in files]
    assert [sessions_of(f) for f in files] == [(1, 1, True)] * pairs   # one whole session in each


def test_a_record_that_comes_while_recording_keeps_the_session_and_stop_ends_it(session, tmp_path):
    svc = RecorderService(session, "default", tmp_path)
    try:
        time.sleep(0.3)
        for cmd in ({"start": True}, {"start": True}, {"stop": True}, {"stop": True}):
            session.put(K.record_cmd, to_json(cmd))
        wait_for(lambda: svc.commands_done == 4, 20, "every command carried out")
    finally:
        svc.close()
    files = sorted(tmp_path.glob("default-*.mcap"))
    assert len(files) == 1 and sessions_of(files[0]) == (1, 1, True)


def test_commands_that_wait_behind_a_slow_stop_are_carried_out_in_the_order_they_came(session, tmp_path):
    svc = RecorderService(session, "default", tmp_path)
    try:
        time.sleep(0.3)
        svc.start()
        with svc._lock:                                  # a Stop still finalising: everything after it waits
            for cmd in ({"stop": True}, {"start": True}, {"stop": True}, {"start": True}, {"stop": True}):
                session.put(K.record_cmd, to_json(cmd))
                time.sleep(0.05)
            time.sleep(0.3)
        wait_for(lambda: svc.commands_done == 5, 20, "every command carried out")
        assert svc.recorder is None
    finally:
        svc.close()
    files = sorted(tmp_path.glob("default-*.mcap"))
    assert [sessions_of(f) for f in files] == [(1, 1, True)] * 3


def test_commands_beyond_the_queue_are_refused_busy_and_nothing_else_is_lost(session, tmp_path, monkeypatch):
    from backend.recording import service

    monkeypatch.setattr(service, "COMMAND_DEPTH", 2)
    svc = RecorderService(session, "default", tmp_path)
    gate = svc._lock
    try:
        with gate:                                       # the command thread waits in its first start
            svc._queue("start")
            wait_for(lambda: svc._commands.empty(), 5, "the first command taken")
            svc._queue("stop")
            svc._queue("start")
            svc._queue("stop")                           # a third waiting: refused
            assert svc.error.get("code") == "busy"
        wait_for(lambda: svc.commands_done == 3, 20, "the commands carried out")
        assert svc.recorder is not None                  # the second still records: its Stop was refused
    finally:
        svc.stop()
        svc.close()
    files = sorted(tmp_path.glob("default-*.mcap"))
    assert [sessions_of(f) for f in files] == [(1, 1, True)] * 2
