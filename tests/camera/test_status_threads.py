"""The camera's status against its capture, each in its own thread: frames counted while the
status counts them never break the count (``deque mutated during iteration`` ended the status
thread, and every console then said CAMERA OFFLINE), and a status that fails once is logged and
the next one still goes out."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from backend.bus import camera as bc
from backend.camera.service import CameraService
from backend.camera.source import CameraError, Frame
from tests.labproc import peer

STRESS_S = 30.0        # at most: the run ends at its first failure
PICTURE = np.zeros((2, 2, 3), dtype=np.uint8)


@pytest.fixture()
def svc(rig):
    with peer() as (session, _):
        service = CameraService(session, "camthreads", rig, "nothing-here", (320, 240), 30.0, b"s" * 32, port=0)
        yield service, session
        service.close()


class Burst:
    """A source that gives frames as fast as they are asked for, until ``until`` is set."""

    def __init__(self, until: threading.Event) -> None:
        self.until = until

    def read(self) -> Frame:
        if self.until.is_set():
            raise CameraError("the burst ended")
        return Frame(PICTURE, None, None, time.monotonic())


def test_the_frame_rate_read_while_frames_arrive_from_many_threads_never_fails(svc):
    service, _ = svc
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)                     # the threads take turns often: the race shows soon
    until, failures = threading.Event(), []

    def capture() -> None:
        try:
            service._frames(Burst(until))
        except CameraError:
            pass

    def status() -> None:
        while not until.is_set():
            try:
                fps = service.status().fps
                assert 0 <= fps
            except Exception as exc:                # noqa: BLE001: what the status thread died of
                failures.append(repr(exc))
                until.set()

    threads = [threading.Thread(target=capture) for _ in range(3)] + [threading.Thread(target=status) for _ in range(2)]
    try:
        for th in threads:
            th.start()
        until.wait(STRESS_S)
    finally:
        until.set()
        sys.setswitchinterval(before)
        for th in threads:
            th.join(10)
    assert failures == []
    assert service.measured_fps > 0                 # the frames were counted


def test_a_status_that_fails_once_is_logged_and_the_next_still_goes_out(svc, monkeypatch, caplog):
    service, session = svc
    heard: list[bytes] = []
    sub = session.declare_subscriber(service.keys.camera_status, lambda s: heard.append(s.payload.to_bytes()))
    real, calls = service.status, []

    def once_broken():
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("deque mutated during iteration")
        return real()

    monkeypatch.setattr(service, "status", once_broken)
    deadline = time.monotonic() + 30
    while (len(calls) < 3 or not heard) and time.monotonic() < deadline:
        time.sleep(0.1)
    sub.undeclare()
    assert len(calls) >= 3 and heard, "the status thread stopped after its failure"
    assert "a camera status failed" in caplog.text
