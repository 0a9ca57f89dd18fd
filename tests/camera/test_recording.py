"""A recording holds the camera's frames as ``foxglove.CompressedImage`` (decoded here with
protobuf's own runtime from the schema in the file), each a JPEG that Pillow opens, logged at the
time of the very telemetry tick it shows; the camera's death leaves the loop flying."""

from __future__ import annotations

import io
import signal
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from backend.bus import camera as bc
from backend.bus import keys
from backend.bus.telemetry import unpack_telemetry
from backend.camera.barcode import read
from tests.labproc import Lab, reserve_port, helilab, stop, wait_for

pb = pytest.importorskip("google.protobuf", reason="the test extra installs protobuf")
from tests.protobuf_classes import message_class  # noqa: E402

FPS, RECORD_FPS = 30.0, 10.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory, bus_tier):
    out = tmp_path_factory.mktemp("rec")
    lab = Lab()
    cam = helilab("camera", "--connect", lab.endpoint, "--source", "test", "--port", str(reserve_port()))
    rec = None
    status: list = []
    sub = lab.client.session.declare_subscriber(
        keys.RigKeys("default").camera_status, lambda s: status.append(bc.parse_status(s.payload.to_bytes())))
    try:
        # frames flowing (the camera's own status), rather than a fixed warm-up
        wait_for(lambda: cam.poll() is None and lab.client.telemetry and status and status[-1].fps > 0,
                 60, "the camera's frames")
        rec = helilab("record", "--connect", lab.endpoint, "--out", str(out))
        wait_for(lambda: any(out.glob("*.mcap")), 30, "a recording file")
        time.sleep(5.0)
        seq0 = lab.client.latest().seq
        t0 = time.monotonic()
        cam.send_signal(signal.SIGKILL)              # the camera dies mid-session
        cam.wait(10)
        time.sleep(1.5)
        flown = (lab.client.latest().seq - seq0) * 0.002 / (time.monotonic() - t0)
        stalls = [e for e in lab.client.events if e.get("event") == "stalled"]
    finally:
        sub.undeclare()
        if rec is not None:
            stop(rec)
        if cam.poll() is None:
            stop(cam)
        lab.close()
    return sorted(out.glob("*.mcap"))[-1], flown, stalls


def test_the_loop_flies_on_when_the_camera_dies(recording):
    _, flown, stalls = recording
    assert flown > 0.8, f"the loop ran at {flown:.2f}x real time while the camera died"
    assert not stalls


def test_recorded_frames_decode_and_sit_on_the_tick_they_show(recording):
    path = recording[0]
    ticks: dict[int, tuple[int, float]] = {}        # seq -> (log_time, t)
    frames = []
    with open(path, "rb") as fh:
        for schema, channel, msg in make_reader(fh).iter_messages():
            if channel.topic.endswith("/telemetry"):
                tm = unpack_telemetry(msg.data)
                ticks[tm.seq] = (msg.log_time, tm.t)
            elif channel.topic.endswith("/camera/image"):
                assert (schema.name, schema.encoding, channel.message_encoding) == \
                    ("foxglove.CompressedImage", "protobuf", "protobuf")
                frames.append((msg.log_time, msg.publish_time, message_class(schema.data, schema.name).FromString(msg.data)))
    assert ticks and frames
    span = (max(lt for lt, _ in ticks.values()) - min(lt for lt, _ in ticks.values())) / 1e9
    rate = len(frames) / span
    assert 0.6 * RECORD_FPS < rate < 1.3 * RECORD_FPS, f"{len(frames)} frames in {span:.1f} s"
    matched = 0
    for log_time, publish_time, m in frames:
        assert m.format == "jpeg"
        with Image.open(io.BytesIO(m.data)) as img:
            assert img.format == "JPEG" and img.size == (640, 480)
            seq = read(np.asarray(img.convert("RGB")))
        assert seq is not None, "a recorded frame without its tick"
        stamp = m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos
        assert abs(stamp - log_time) <= 2_000_000, "the image's stamp is not on the file's clock (its log time)"
        if seq in ticks:
            matched += 1
            tel_log, tel_t = ticks[seq]
            assert abs(log_time - tel_log) <= 1e9 / FPS, "a frame logged more than a frame away from its tick"
            assert publish_time == pytest.approx(tel_t * 1e9, abs=1e3)
    assert matched >= 0.9 * len(frames), f"only {matched} of {len(frames)} frames show a recorded tick"
