"""Recordings: live session -> MCAP -> replay exact; crash safety; damaged files; schemas; export."""

import json
import re
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from backend.bus import keys
from backend.bus.telemetry import TELEMETRY_MSG, unpack_telemetry
from backend.recording.export import collect, export
from backend.recording.reader import RecordingError, ScanReport, repair, scan
from backend.recording.replay import replay_rig_name
from tests.labproc import Client, helilab, stop, wait_for
from tests.recording.studio import studio_read

jsonschema = pytest.importorskip("jsonschema", reason="the test extra installs jsonschema")


def telemetry_of(path):
    return [r for r in scan(path) if r.topic.endswith("/telemetry")]


def test_recording_holds_every_channel_with_metadata(recorded):
    path, _ = recorded
    report = ScanReport()
    topics = Counter(r.topic for r in scan(path, report))
    assert report.finalised and not report.problems()
    for suffix in ("telemetry", "status", "health", "event", "config/changed", "cmd/arm", "cmd/reference",
                   "cmd/joystick"):
        assert topics[f"helilab/default/{suffix}"] > 0, suffix
    assert topics["helilab/default/telemetry"] > 500 * 3
    assert topics["helilab/default/telemetry/batch"] == 0      # the same ticks again: never recorded
    meta = report.metadata["helilab"]
    assert meta["rig"] == "default" and json.loads(meta["params"])["k_f"] == pytest.approx(0.1452, abs=1e-4)
    assert json.loads(meta["config"])["mode"] == "lqr_i" and meta["software"].startswith("helilab")


def skipped_ticks_explained(path, seqs) -> bool:
    """No telemetry lost: between the first and the last recorded health message, the recording
    holds as many ticks as the loop says it executed (health's ``ticks``, since start); a gap in
    the tick index is a tick the loop skipped after an overrun, not a message the recorder lost."""
    health_at, ticks, n_tel = [], [], 0
    for r in scan(path):
        if r.topic.endswith("/telemetry"):
            n_tel += 1
        elif r.topic.endswith("/health"):
            health_at.append(n_tel)
            ticks.append(json.loads(r.data)["ticks"])
    if len(ticks) < 2:
        return False
    recorded = health_at[-1] - health_at[0]
    return abs(recorded - (ticks[-1] - ticks[0])) <= 3     # a tick or two either side of each health


def test_telemetry_is_lossless_at_the_loop_rate(recorded):
    path, _ = recorded
    seqs = np.array([unpack_telemetry(r.data).seq for r in telemetry_of(path)])
    assert np.all(np.diff(seqs) >= 1)           # in order, none twice
    assert skipped_ticks_explained(path, seqs)


def _validate_cdr(data: bytes) -> None:
    """Check CDR bytes against the ROS 2 message definition itself (not our struct)."""
    size = {"float64": 8, "float32": 4, "uint32": 4, "int32": 4, "uint8": 1}
    total = 4
    for line in TELEMETRY_MSG.splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        typ, _name = line.split()
        m = re.match(r"(\w+)(?:\[(\d+)\])?$", typ)
        n = int(m.group(2) or 1)
        total = (total - 4 + size[m.group(1)] - 1) // size[m.group(1)] * size[m.group(1)] + 4   # alignment
        total += size[m.group(1)] * n
    assert data[:4] == b"\x00\x01\x00\x00" and len(data) == total


def test_every_message_validates_against_its_channel_schema(recorded):
    path, _ = recorded
    for r in scan(path):
        if r.schema_encoding == "jsonschema":
            jsonschema.validate(json.loads(r.data), json.loads(r.schema_data))
        elif r.schema_encoding == "protobuf":      # the 3D panel's channels, decoded by test_studio_reader
            assert r.message_encoding == "protobuf" and r.data
            assert r.schema_name in ("foxglove.FrameTransforms", "foxglove.SceneUpdate")
        else:
            assert (r.schema_encoding, r.message_encoding) == ("ros2msg", "cdr")
            _validate_cdr(r.data)


def test_replay_republishes_every_telemetry_value_exactly(recorded):
    path, lab = recorded
    rig = replay_rig_name(path)
    c = Client(lab.endpoint, rig=rig)
    rep = helilab("replay", str(path), "--connect", lab.endpoint, "--speed", "4", "--play")
    try:
        got, batched = [], []
        c.session.declare_subscriber(keys.RigKeys(rig).telemetry, lambda s: got.append(s.payload.to_bytes()))
        c.session.declare_subscriber(keys.RigKeys(rig).telemetry_batch,
                                     lambda s: batched.append(s.payload.to_bytes()))
        expected = [r.data for r in telemetry_of(path)]
        try:
            wait_for(lambda: len(got) >= len(expected) and len(b"".join(batched)) >= len(b"".join(expected)),
                     30, "the replayed telemetry")
        except TimeoutError:
            pass                               # the comparisons below say what is missing
        assert got == expected
        assert b"".join(batched) == b"".join(expected) and len(batched) < len(expected) / 5   # batches, in order
        ok, reply = c.query(keys.RigKeys(rig).config_set, {"set": {"mode": "pd"}})
        assert not ok and "accepts no commands" in reply["error"]["message"]
        ok, reply = c.query(keys.RigKeys(rig).config)
        assert ok and reply["config"]["mode"] == "lqr_i"
    finally:
        c.close()
        stop(rep)


def recorder_messages(lab, at_least: int, timeout: float = 60.0) -> None:
    """Wait until a recorder on ``lab``'s bus says it has written ``at_least`` messages."""
    seen: list[dict] = []
    sub = lab.client.session.declare_subscriber(keys.RigKeys("default").record_status,
                                               lambda s: seen.append(json.loads(s.payload.to_bytes())))
    try:
        wait_for(lambda: seen and seen[-1].get("recording") and seen[-1].get("messages", 0) >= at_least,
                 timeout, f"the recorder at {at_least} messages")
    finally:
        sub.undeclare()


def test_sigkilled_recorder_loses_at_most_the_last_second(recorded, tmp_path, node):
    """The package's lab (flying since ``recorded``) and a recorder of the test's own, SIGKILLed."""
    lab = recorded[1]
    rec = helilab("record", "--connect", lab.endpoint, "--out", str(tmp_path))
    recorder_messages(lab, 2000)           # a few seconds of the loop's 500 Hz and the rest
    seq_at_kill = lab.client.latest().seq
    rec.send_signal(signal.SIGKILL)
    rec.wait()
    path = next(tmp_path.glob("*.mcap"))
    report = ScanReport()
    tel = [r for r in scan(path, report) if r.topic.endswith("/telemetry")]
    assert not report.finalised
    last = unpack_telemetry(tel[-1].data).seq
    assert seq_at_kill - last <= 500 + 50             # one second at 500 Hz, plus bus slack
    assert len(tel) > 500
    fixed, rep2 = repair(path)
    again = ScanReport()
    assert len([r for r in scan(fixed, again) if r.topic.endswith("/telemetry")]) == len(tel)
    assert again.finalised
    # Foxglove Studio's readers: the stream reader plays the unfinalised file, the indexed one the repair
    ours = Counter(r.topic for r in scan(path))
    got = studio_read(path, node)
    assert got["reader"] == "stream" and got["errors"] == [] and got["schema_errors"] == {}
    assert got["by_topic"] == dict(ours) and got["decoded"] == got["by_topic"]
    got = studio_read(fixed, node)
    assert got["reader"] == "indexed" and got["errors"] == [] and got["by_topic"] == dict(ours)


def _inside_a_chunk(path) -> int:
    """A byte offset in the middle of the recording's middle chunk (message indexes are not CRC-checked)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    mid = chunks[len(chunks) // 2]
    return mid.chunk_start_offset + mid.chunk_length // 2


def test_truncated_and_bitflipped_files_give_clear_errors(recorded, tmp_path):
    path, _ = recorded
    data = path.read_bytes()
    n_all = len(telemetry_of(path))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    report = ScanReport()
    n_cut = sum(1 for _ in scan(cut, report))
    assert 0 < n_cut and report.truncated_at is not None and "ends mid-record" in report.problems()
    assert report.partial_bytes == len(data) // 2 - report.truncated_at > 0 and report.clean_end is None
    flipped = bytearray(data)
    flipped[_inside_a_chunk(path)] ^= 0x10       # in compressed data, which the chunk's CRC covers
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(flipped))
    report = ScanReport()
    n_flip = len([r for r in scan(bad, report) if r.topic.endswith("/telemetry")])
    assert report.problems() and n_flip < n_all
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a recording at all")
    with pytest.raises(RecordingError, match="not an MCAP recording"):
        list(scan(junk))
    huge = tmp_path / "huge.mcap"        # a record claiming 2^60 bytes: refused, not allocated
    huge.write_bytes(data[:8] + b"\x01" + (1 << 60).to_bytes(8, "little") + b"\x00" * 64)
    report = ScanReport()
    assert list(scan(huge, report)) == [] and report.problems()


@pytest.mark.parametrize("fmt", ["csv", "mat"])
def test_export_round_trips(recorded, tmp_path, fmt):
    path, _ = recorded
    per, _ = collect(path, 1.0, 3.0)
    tel = per["telemetry"]
    out, _ = export(path, fmt, tmp_path / ("x.mat" if fmt == "mat" else "csv"), 1.0, 3.0)
    if fmt == "csv":
        assert not (out / "tf.csv").exists() and not (out / "scene.csv").exists()   # protobuf: not exported
        rows = (out / "telemetry.csv").read_text().splitlines()
        header = rows[0].split(",")
        vals = np.array([[float(v) for v in r.split(",")[:len(header)] if v not in ("lqr_i", "lqr", "derivative")]
                         for r in rows[1:]])
        assert len(vals) == len(tel)
        i = header.index("u_Vf")
        num = [h for h in header if h not in ("mode", "estimator")]
        np.testing.assert_array_equal(vals[:, num.index("u_Vf")], [d["u_Vf"] for _, d in tel])
        assert i >= 0
    else:
        mat = scipy.io.loadmat(out, simplify_cells=True)
        t = mat["telemetry"]
        np.testing.assert_array_equal(t["u_Vf"], [d["u_Vf"] for _, d in tel])
        np.testing.assert_array_equal(t["t"], [tt for tt, _ in tel])
        assert 1.0 <= t["t"].min() and t["t"].max() <= 3.0


def test_console_start_stop_records_a_session(recorded, tmp_path):
    """What the console's Record/Stop buttons send, to the recorder service helilab up starts (on the
    package's lab)."""
    lab = recorded[1]
    svc = helilab("record", "--service", "--connect", lab.endpoint, "--out", str(tmp_path))
    try:
        seen = []
        lab.client.session.declare_subscriber(keys.RigKeys("default").record_status,
                                              lambda s: seen.append(json.loads(s.payload.to_bytes())))
        wait_for(lambda: seen, 20, "the recorder's status")
        assert seen[-1]["recording"] is False
        lab.client.put(keys.RigKeys("default").record_cmd, {"start": True})
        wait_for(lambda: seen[-1]["recording"] is True and seen[-1]["messages"] > 1500, 30, "a second recorded")
        lab.client.put(keys.RigKeys("default").record_cmd, {"stop": True})
        wait_for(lambda: seen[-1]["recording"] is False, 30, "the recording stopped")
        files = list(tmp_path.glob("default-*.mcap"))
        assert len(files) == 1 and files[0].name in seen[-1]["sessions"]
        report = ScanReport()
        assert sum(1 for r in scan(files[0], report) if r.topic.endswith("/telemetry")) > 500
        assert report.finalised
    finally:
        stop(svc)


def test_replay_pause_seek_speed_and_bad_commands(recorded):
    path, lab = recorded
    rig = replay_rig_name(path)
    c = Client(lab.endpoint, rig=rig)
    rep = helilab("replay", str(path), "--connect", lab.endpoint, "--speed", "0.5", "--play")
    try:
        status = []
        c.session.declare_subscriber(keys.RigKeys(rig).replay_status, lambda s: status.append(json.loads(s.payload.to_bytes())))
        wait_for(lambda: status, 20, "the replay's status")
        c.put(keys.RigKeys(rig).replay_cmd, {"pause": True})
        time.sleep(0.4)
        t_paused = status[-1]["t"]
        time.sleep(0.5)
        assert status[-1]["paused"] and status[-1]["t"] == t_paused
        c.put(keys.RigKeys(rig).replay_cmd, {"seek": 1.0, "speed": 2.0, "pause": False})
        time.sleep(0.5)
        assert status[-1]["speed"] == 2.0 and 1.0 <= status[-1]["t"] <= 2.5
        for bad in ({"speed": 50}, {"seek": -1}, {"rewind": 1}):
            c.put(keys.RigKeys(rig).replay_cmd, bad)
        time.sleep(0.4)
        assert sum(1 for e in c.events if e.get("event") == "rejected") >= 3
        assert status[-1]["speed"] == 2.0
    finally:
        c.close()
        stop(rep)


def test_a_replay_of_a_file_without_its_index_plays_a_repaired_copy_and_deletes_it(recorded, tmp_path):
    """A recording cut short (a crash: no summary) is replayed from a repaired copy in a folder of its
    own, which the replay removes when it ends: repeated replays leave nothing behind."""
    import threading

    from backend.bus.session import open_session
    from backend.recording.replay import Replayer

    path, lab = recorded
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    with open_session("client", [], [lab.endpoint]) as session:
        rep = Replayer(session, cut, "replay-cut", speed=10.0)
        copy = rep.path
        assert copy != cut and copy.exists() and rep.duration > 0
        stop = threading.Event()
        threading.Timer(0.5, stop.set).start()
        rep.run(stop)
    assert not copy.exists() and not copy.parent.exists() and cut.read_bytes() == data[: len(data) * 3 // 4]
