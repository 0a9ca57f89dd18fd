"""Recording names never collide and no existing file is ever opened for writing."""

import datetime as dt
import time

import pytest

from backend.bus import keys
from backend.recording.reader import ScanReport, scan
from backend.recording.service import RecorderService
from backend.recording.writer import McapRecorder, create_session_file, session_file
from tests.labproc import peer, wait_for

KEY = keys.RigKeys("default").status
WHEN = dt.datetime(2026, 5, 4, 12, 0, 0, 123456, tzinfo=dt.timezone.utc)


def _topics(path):
    report = ScanReport()
    return [r.data for r in scan(path, report) if r.topic == KEY], report


def test_two_recordings_at_the_same_instant_get_two_files(tmp_path):
    paths = []
    for i in range(2):
        path, fh = create_session_file(tmp_path, "default", WHEN)
        rec = McapRecorder(path, "default", {"rig": "default"}, fh)
        rec.put(KEY, b'{"seq": %d}' % i)
        rec.close()
        paths.append(path)
    assert paths[0] != paths[1]
    assert paths[0].name == "default-20260504-120000-123.mcap"
    assert paths[1].name == "default-20260504-120000-123-1.mcap"
    for i, path in enumerate(paths):          # each keeps its own message: nothing overwritten
        data, report = _topics(path)
        assert data == [b'{"seq": %d}' % i] and report.finalised


def test_the_recorder_refuses_an_existing_file(tmp_path):
    path = session_file(tmp_path, "default", WHEN)
    path.write_bytes(b"an earlier session")
    with pytest.raises(FileExistsError):
        McapRecorder(path, "default", {})
    assert path.read_bytes() == b"an earlier session"


def test_record_stop_record_stop_within_a_second_keeps_both(tmp_path):
    with peer() as (session, _):
        svc = RecorderService(session, "default", tmp_path)
        try:
            pub = session.declare_publisher(KEY)
            t0 = time.monotonic()
            for i in range(2):
                svc.start()
                pub.put(b'{"seq": %d}' % i)
                wait_for(lambda: svc.recorder.messages >= 1, 5, "the message recorded")
                svc.stop()
            elapsed = time.monotonic() - t0
        finally:
            svc.close()
    files = sorted(tmp_path.glob("default-*.mcap"))
    assert elapsed < 1.0, "the two sessions should fall within one second"
    assert len(files) == 2, files
    assert sorted(d for f in files for d in _topics(f)[0]) == [b'{"seq": 0}', b'{"seq": 1}']
