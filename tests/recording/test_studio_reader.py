"""A cleanly stopped recording read by the libraries Foxglove Studio reads MCAP with.

``studio_read.mjs`` opens the file with ``@mcap/core``'s indexed reader, reads every message
and decodes each (CDR telemetry, protobuf transforms and scene, JSON against its schema);
this test records a live session with a configuration change, stops the recorder with SIGINT
and checks the node script's counts against the recorder's own and helilab's reader.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from backend.bus import keys
from backend.recording.reader import ScanReport, repair, scan
from tests.labproc import Lab, helilab, stop

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "studio_read.mjs"
RIG = keys.RigKeys("default")


def studio_read(path: Path) -> dict:
    """Run the node reader on ``path``; fails (never skips) when node or its packages are missing."""
    node = shutil.which("node")
    if node is None:
        pytest.fail("node is not installed: the Studio-reader test needs Debian's nodejs and npm "
                    "(.ci/run installs them; by hand: apt-get install nodejs npm)")
    if not (HERE / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail(f"the npm packages are missing: run 'npm ci --prefix {HERE.relative_to(HERE.parents[1])}' "
                    "(.ci/run does)")
    out = subprocess.run([node, str(SCRIPT), str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def clean_recording(tmp_path_factory) -> tuple[Path, int]:
    """A live session with an applied configuration change, recorder stopped by SIGINT."""
    out = tmp_path_factory.mktemp("studio")
    lab = Lab("sim")
    try:
        rec = helilab("record", "--connect", lab.endpoint, "--out", str(out))
        time.sleep(2.0)
        lab.client.put(RIG.arm, {})
        lab.client.hold(RIG.reference, {"edot_c": 0.2}, 1.0)
        ok, reply = lab.client.query(RIG.config, {"set": {"mode": "lqr", "lqr": {"q": [30, 10, 50]}}})
        assert ok, reply
        time.sleep(1.0)
        log = stop(rec)
    finally:
        lab.close()
    m = re.search(r"(\d+) messages in (\S+\.mcap)", log)
    assert m, log
    return Path(m.group(2)), int(m.group(1))


def test_studio_indexed_reader_reads_and_decodes_every_message(clean_recording):
    path, recorded = clean_recording
    got = studio_read(path)
    assert got["reader"] == "indexed"
    assert got["errors"] == [] and got["schema_errors"] == {}
    report = ScanReport()
    ours = Counter(r.topic for r in scan(path, report))
    assert report.finalised and not report.problems()
    assert got["messages"] == recorded == sum(ours.values())
    assert got["by_topic"] == dict(ours)
    assert got["decoded"] == got["by_topic"]                 # every message of every channel decoded
    tel = RIG.telemetry
    assert got["by_topic"][tel] > 1000 and got["by_topic"][RIG.config_changed] >= 1
    seq = np.array(got["telemetry_seq"])
    assert len(seq) == got["by_topic"][tel] and np.all(np.diff(seq) == 1)


def test_studio_sees_the_rig_tree_and_its_parts(clean_recording):
    path, _ = clean_recording
    got = studio_read(path)
    assert got["schemas"][RIG.key("tf")] == "protobuf:foxglove.FrameTransforms"
    assert got["schemas"][RIG.key("scene")] == "protobuf:foxglove.SceneUpdate"
    frames = {tuple(f) for f in got["frames"]}
    assert {("world", "travel"), ("travel", "elevation"), ("elevation", "pitch")} <= frames
    assert {("world", "estimate/travel"), ("estimate/travel", "estimate/elevation"),
            ("estimate/elevation", "estimate/pitch")} <= frames
    parts = dict((i, f) for i, f in got["entities"])
    for part, frame in (("base", "world"), ("arm", "elevation"), ("counterweight", "elevation"),
                        ("head", "pitch"), ("front_motor", "pitch"), ("back_motor", "pitch")):
        assert parts.get(part) == frame, (part, parts)
    seconds = (len(got["telemetry_seq"]) - 1) * 0.002                   # loop time recorded, at 500 Hz
    assert got["by_topic"][RIG.key("tf")] >= 30 * seconds - 1             # transforms at >= 30 Hz


def test_a_sigkilled_recording_plays_in_studios_stream_reader_and_repaired_in_its_indexed_one(tmp_path):
    lab = Lab("sim")
    try:
        rec = helilab("record", "--connect", lab.endpoint, "--out", str(tmp_path))
        time.sleep(3.5)
        rec.send_signal(signal.SIGKILL)
        rec.wait()
    finally:
        lab.close()
    path = next(tmp_path.glob("*.mcap"))
    report = ScanReport()
    ours = Counter(r.topic for r in scan(path, report))
    assert not report.finalised and ours[RIG.telemetry] > 500
    got = studio_read(path)
    assert got["reader"] == "stream" and got["errors"] == [] and got["schema_errors"] == {}
    assert got["by_topic"] == dict(ours) and got["decoded"] == got["by_topic"]
    fixed, _ = repair(path, tmp_path / "fixed.mcap")
    again = studio_read(fixed)
    assert again["reader"] == "indexed" and again["errors"] == [] and again["by_topic"] == dict(ours)
