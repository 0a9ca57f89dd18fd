"""One time base per recording: telemetry, camera frames and the derived 3D channels on the same clock."""

from __future__ import annotations

import pytest

from backend.bus.camera import decode_image, encode_image
from backend.bus.messages import MessageError
from backend.bus.telemetry import pack_telemetry
from backend.foxglove.rig import rig_channels
from backend.recording.replay import _on_bus
from backend.recording.stamps import Stamper, restamp_image
from plant.params import HeliParams

RIG = "helilab/default/"
WALL = 1_797_000_000_000_000_000          # arrival time of the first tick [ns since the epoch]


def _tick(k: int) -> bytes:
    return pack_telemetry(k * 0.002, k, 0, [0.1, 0.2, 0.3], [0.0] * 6, [0.0] * 6, [0.5, 0.5], "lqr_i", "full", True)


def test_a_frame_is_logged_and_stamped_at_its_ticks_wall_clock_time():
    stamp = Stamper()
    early = encode_image(b"jpeg", 0.0)
    data, log_ns, pub = stamp(RIG + "camera/image", early, WALL - 5_000_000)      # before any tick: arrival
    assert log_ns == WALL - 5_000_000 and decode_image(data).t == pytest.approx(log_ns / 1e9, abs=1e-6)
    for k in range(100, 200):
        _, tel_ns, tel_pub = stamp(RIG + "telemetry", _tick(k), WALL + (k - 100) * 2_000_000 + (37_000 if k > 100 else 0))
        assert tel_pub is None                              # the log time (t is in the payload)
    assert tel_ns == pytest.approx(WALL + 99 * 2_000_000, abs=1)                  # anchored at the first tick, not drifting with arrival
    data, log_ns, pub = stamp(RIG + "camera/image", encode_image(b"jpeg", 150 * 0.002), WALL + 10**9)
    img = decode_image(data)
    assert log_ns == pytest.approx(WALL + 50 * 2_000_000, abs=1) and pub == 300_000_000
    assert round(img.t * 1e9) == pytest.approx(log_ns, abs=1_000) and img.data == b"jpeg"
    assert img.t > 1.7e9                                      # the wall clock, not 1970 + loop time
    # the replay puts the frame on the bus with its loop time again
    assert decode_image(_on_bus("camera/image", data, pub)).t == pytest.approx(0.3, abs=1e-9)


def test_the_derived_transforms_and_scene_carry_their_ticks_log_time():
    stamp, derive = Stamper(), rig_channels(HeliParams(), "default")
    for k in range(50):
        data, log_ns, _ = stamp(RIG + "telemetry", _tick(k), WALL + k * 2_000_000)
        for topic, _, payload, dns in derive(RIG + "telemetry", data, log_ns):
            assert dns == log_ns, topic


def test_a_restart_of_the_loop_anchors_again_and_bad_frames_pass_as_they_came():
    stamp = Stamper()
    stamp(RIG + "telemetry", _tick(500), WALL)
    _, log_ns, _ = stamp(RIG + "telemetry", _tick(0), WALL + 7 * 10**9)          # ticks went back: a restart
    assert log_ns == WALL + 7 * 10**9
    junk = b"\x08\x01not an image"
    assert stamp(RIG + "camera/image", junk, WALL) == (junk, WALL, None)
    assert stamp(RIG + "status", b"{}", WALL + 3) == (b"{}", WALL + 3, None)
    with pytest.raises(MessageError):
        restamp_image(encode_image(b"j", 1.0), -1)
