"""A cleanly stopped recording read by the libraries Foxglove Studio reads MCAP with.

``studio_read.mjs`` opens the file with ``@mcap/core``'s indexed reader, reads every message
and decodes each (CDR telemetry, protobuf transforms and scene, JSON against its schema); the
recording is the package's live session with an applied configuration change, its recorder
stopped with SIGINT, and the node script's counts are checked against the recorder's own and
helilab's reader. (The SIGKILLed file's stream read is in ``test_recording.py``.)
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from tests.recording.test_recording import skipped_ticks_explained

from backend.bus import keys
from backend.foxglove.rig import TF_RATE_HZ
from backend.recording.reader import ScanReport, scan
from tests.recording.studio import studio_read

RIG = keys.RigKeys("default")


def test_studio_indexed_reader_reads_and_decodes_every_message(recorded, node):
    path, _ = recorded
    got = studio_read(path, node)
    assert got["reader"] == "indexed"
    assert got["errors"] == [] and got["schema_errors"] == {}
    report = ScanReport()
    ours = Counter(r.topic for r in scan(path, report))
    assert report.finalised and not report.problems()
    assert got["messages"] == recorded.messages == sum(ours.values())
    assert got["by_topic"] == dict(ours)
    assert got["decoded"] == got["by_topic"]                 # every message of every channel decoded
    assert got["by_topic"][RIG.telemetry] > 1000 and got["by_topic"][RIG.config_changed] >= 1
    seq = np.array(got["telemetry_seq"])
    assert len(seq) == got["by_topic"][RIG.telemetry] and np.all(np.diff(seq) >= 1)
    assert skipped_ticks_explained(path, seq)


def test_studio_sees_the_rig_tree_and_its_parts(recorded, node):
    path, _ = recorded
    got = studio_read(path, node)
    assert got["schemas"][RIG.key("tf")] == "protobuf:foxglove.FrameTransforms"
    assert got["schemas"][RIG.key("scene")] == "protobuf:foxglove.SceneUpdate"
    frames = {tuple(f) for f in got["frames"]}
    assert {("world", "travel"), ("travel", "elevation"), ("elevation", "pitch")} <= frames
    assert {("world", "estimate/travel"), ("estimate/travel", "estimate/elevation"),
            ("estimate/elevation", "estimate/pitch")} <= frames
    parts = dict((i, f) for i, f in got["entities"])
    for part, frame in (("base", "world"), ("arm", "elevation"), ("counterweight", "elevation"),
                        ("head", "pitch"), ("front_motor", "pitch"), ("back_motor", "pitch"),
                        ("estimate/arm", "estimate/elevation"), ("estimate/head", "estimate/pitch")):
        assert parts.get(part) == frame, (part, parts)
    seconds = (len(got["telemetry_seq"]) - 1) * 0.002                   # loop time recorded, at 500 Hz
    assert TF_RATE_HZ >= 30 and got["by_topic"][RIG.key("tf")] >= TF_RATE_HZ * seconds - 1
