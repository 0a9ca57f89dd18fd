"""A fresh recording with the camera on has one clock: every channel's log times, and every header
stamp (transforms, scene, camera frames), on the wall clock of the session, within a tick."""

from __future__ import annotations

import json
import time
from collections import defaultdict

import pytest
from mcap.reader import make_reader

from backend.bus import camera as bc
from backend.bus import keys
from backend.bus.telemetry import unpack_telemetry
from tests.labproc import Lab, helilab, reserve_port, stop, wait_for

pb = pytest.importorskip("google.protobuf", reason="the test extra installs protobuf")
from tests.protobuf_classes import message_class  # noqa: E402

RIG = keys.RigKeys("default")
TICK_NS = 2_000_000


def _ns(stamp) -> int:
    return stamp.seconds * 1_000_000_000 + stamp.nanos


@pytest.fixture(scope="module")
def with_camera(tmp_path_factory, bus_tier):
    out = tmp_path_factory.mktemp("clock")
    lab = Lab()
    cam = helilab("camera", "--connect", lab.endpoint, "--source", "test", "--port", str(reserve_port()))
    status: list = []
    sub = lab.client.session.declare_subscriber(
        RIG.camera_status, lambda s: status.append(bc.parse_status(s.payload.to_bytes())))
    written: list[int] = []
    try:
        wait_for(lambda: cam.poll() is None and lab.client.telemetry and status and status[-1].fps > 0,
                 60, "the camera's frames")
        began = time.time_ns()
        rec = helilab("record", "--connect", lab.endpoint, "--out", str(out))
        rsub = lab.client.session.declare_subscriber(
            RIG.record_status, lambda s: written.append(json.loads(s.payload.to_bytes()).get("messages", 0)))
        wait_for(lambda: written and written[-1] >= 1500, 60, "three seconds recorded")
        rsub.undeclare()
        stop(rec)
        ended = time.time_ns()
        yield sorted(out.glob("*.mcap"))[-1], began, ended
    finally:
        sub.undeclare()
        stop(cam)
        lab.close()


def test_every_channels_log_times_and_header_stamps_share_the_wall_clock(with_camera):
    path, began, ended = with_camera
    log_times: dict[str, list[int]] = defaultdict(list)
    stamps: dict[str, list[tuple[int, int]]] = defaultdict(list)       # topic -> (log time, header stamp)
    anchors = set()
    classes = {}
    with open(path, "rb") as fh:
        for schema, channel, msg in make_reader(fh).iter_messages():
            log_times[channel.topic].append(msg.log_time)
            if channel.topic == RIG.telemetry:
                anchors.add(msg.log_time - round(unpack_telemetry(msg.data).t * 1e9))
            if schema is None or schema.encoding != "protobuf":
                continue
            cls = classes.setdefault(schema.name, message_class(schema.data, schema.name))
            m = cls.FromString(msg.data)
            if schema.name == "foxglove.FrameTransforms":
                heads = [_ns(t.timestamp) for t in m.transforms]
            elif schema.name == "foxglove.SceneUpdate":
                heads = [_ns(e.timestamp) for e in m.entities]
            else:
                heads = [_ns(m.timestamp)]
            stamps[channel.topic] += [(msg.log_time, h) for h in heads]
    assert {RIG.telemetry, RIG.key("tf"), RIG.key("scene"), RIG.key("camera/image")} <= set(stamps) | set(log_times)
    assert {RIG.key("tf"), RIG.key("scene"), RIG.key("camera/image")} <= set(stamps)
    for topic, pairs in stamps.items():
        off = max(abs(h - lt) for lt, h in pairs)
        assert off <= TICK_NS, f"{topic}: a header stamp {off} ns from its log time"
    for topic, times in log_times.items():            # the session's wall clock, for every channel
        assert began - 10**9 <= min(times) and max(times) <= ended + 10**9, topic
    assert max(anchors) - min(anchors) <= TICK_NS            # telemetry: the tick's time on one anchor
