"""The camera service on its own: links refused unless signed, a slow MJPEG viewer skips frames
instead of queueing them, bounded offers, a missing or busy device reported and retried."""

from __future__ import annotations

import errno
import json
import socket
import time
import urllib.error
import urllib.request

import av
import pytest

from backend.bus import camera as bc
from backend.camera import source as camsrc
from backend.camera.service import CameraService
from backend.camera.source import CameraError, LoopClock, V4L2Source
from backend.cli.camera import CameraArgError, parse_size
from tests.labproc import peer

SECRET = b"s" * 32


@pytest.fixture(scope="module")
def session():
    with peer() as (s, _):
        yield s


@pytest.fixture(scope="module")
def svc(session, rig):
    service = CameraService(session, "camtest", rig, "test", (320, 240), 30.0, SECRET, port=0)
    yield service
    service.close()


def get(url: str, data: bytes | None = None, timeout: float = 5.0) -> tuple[int, bytes, str]:
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"} if data else {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), ""


def signed(svc, path: str, **kw) -> str:
    return f"{svc.url}/{path}?{bc.signed_query(SECRET, 'camtest', **kw)}"


@pytest.mark.parametrize("path", ["player", "mjpeg", "frame.jpg", "offer"])
@pytest.mark.parametrize("query", ["", "?rig=camtest", "?rig=camtest&exp=9999999999&sig=" + "0" * 64,
                                   "?rig=other&exp={exp}&sig={sig}", "?rig=camtest&exp=100&sig={old}"])
def test_unsigned_expired_or_forged_requests_are_refused(svc, path, query):
    q = dict(kv.split("=") for kv in bc.signed_query(SECRET, "camtest").split("&"))
    old = bc.signature(SECRET, "camtest", 100)
    url = f"{svc.url}/{path}" + query.format(exp=q["exp"], sig=q["sig"], old=old)
    code, body, _ = get(url, data=b"{}" if path == "offer" else None)
    assert code == 403 and b"refused" in body


def test_a_signed_link_opens_the_player_and_a_frame(svc):
    code, body, ctype = get(signed(svc, "player"))
    assert code == 200 and b"RTCPeerConnection" in body and ctype.startswith("text/html")
    deadline = time.monotonic() + 10
    while (code := get(signed(svc, "frame.jpg"))[0]) != 200 and time.monotonic() < deadline:
        time.sleep(0.2)
    code, body, ctype = get(signed(svc, "frame.jpg"))
    assert code == 200 and ctype == "image/jpeg" and body[:2] == b"\xff\xd8"


@pytest.mark.parametrize("body,code", [(b"not json", 400), (json.dumps({"sdp": "v=0", "type": "answer"}).encode(), 400),
                                       (json.dumps({"sdp": "x" * 13000, "type": "offer"}).encode(), 400),
                                       (json.dumps({"sdp": "garbage", "type": "offer"}).encode(), 400),
                                       (b"{" + b" " * 20000 + b"}", 413)])
def test_bad_offers_are_refused(svc, body, code):
    assert get(signed(svc, "offer"), data=body)[0] == code


def test_a_slow_mjpeg_viewer_gets_the_newest_frames_not_a_backlog(svc):
    host, port = svc.url.split("//")[1].split(":")
    path = signed(svc, "mjpeg").split(f":{port}", 1)[1]
    with socket.create_connection((host, int(port)), timeout=5) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
        time.sleep(3.0)                        # 90 frames go by while this viewer reads nothing
        published = svc.hub.count
        got = b""
        s.settimeout(5)
        deadline = time.monotonic() + 5
        while got.count(b"--helilabframe") < 12 and time.monotonic() < deadline:
            got += s.recv(65536)
    # what reached the viewer after its stall: a few buffered frames, then frames as they come
    assert got.count(b"--helilabframe") >= 12
    assert svc.hub.count - published < 60, "the camera slowed down for a slow viewer"
    assert svc.server.sent_bytes < 40 * 30_000, "frames were queued for the slow viewer"


def test_the_status_on_the_bus_says_frames_flow(svc, session):
    got = []
    sub = session.declare_subscriber(svc.keys.camera_status, lambda s: got.append(bc.parse_status(s.payload.to_bytes())))
    try:
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        sub.undeclare()
    assert got and got[-1].fps > 10 and got[-1].url == svc.url and got[-1].error == ""


@pytest.mark.parametrize("err,words", [(errno.EBUSY, "is busy"), (errno.ENOENT, "no camera at"),
                                       (errno.EIO, "gave no video")])
def test_device_errors_say_what_to_do(monkeypatch, err, words):
    def fail(*args, **kwargs):
        raise OSError(err, "simulated")         # what PyAV raises for a device that will not open

    monkeypatch.setattr(av, "open", fail)
    with pytest.raises(CameraError, match=words):
        V4L2Source("/dev/video7", LoopClock(), (640, 480), 30)


def test_a_missing_device_is_reported_and_retried(session, rig, monkeypatch):
    monkeypatch.setattr("backend.camera.service.RETRY_S", 0.2)
    tries = []
    real = camsrc.V4L2Source

    def counting(*a, **kw):
        tries.append(time.monotonic())
        return real(*a, **kw)

    monkeypatch.setattr("backend.camera.source.V4L2Source", counting)
    service = CameraService(session, "camgone", rig, "/dev/video-none", (320, 240), 30.0, SECRET, port=0)
    try:
        time.sleep(1.5)
        st = service.status()
        assert "no camera at /dev/video-none" in st.error and st.fps == 0
        assert len(tries) >= 3, "the service gave up instead of retrying"
        assert get(f"{service.url}/player?{bc.signed_query(SECRET, 'camgone')}")[0] == 200   # still serving
    finally:
        service.close()


def test_a_taken_port_is_a_clear_error(session, rig, svc):
    port = int(svc.url.rsplit(":", 1)[1])
    with pytest.raises(CameraError, match="pick another --port"):
        CameraService(session, "camtwo", rig, "test", (320, 240), 30.0, SECRET, port=port)


@pytest.mark.parametrize("text,ok", [("640x480", (640, 480)), ("1280x720", (1280, 720)), ("641x480", None),
                                     ("0x0", None), ("640", None), ("99999x480", None), ("a x b", None)])
def test_frame_sizes_are_checked(text, ok):
    if ok:
        assert parse_size(text) == ok
    else:
        with pytest.raises(CameraArgError):
            parse_size(text)
