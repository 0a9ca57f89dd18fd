"""The camera's bus messages and links: the burnt-in tick reads back through scaling and
compression, images decode as Foxglove's schema says and hostile bytes are refused, the status
is checked before it reaches a page, signed links open only what they were made for."""

from __future__ import annotations

import io
import json
import os
import stat

import numpy as np
import pytest
from PIL import Image

from backend.bus import camera as bc
from backend.bus.messages import MessageError
from backend.camera.barcode import CELLS, burn, cells, read
from backend.camera.render import RigPainter, rig_points


@pytest.mark.parametrize("seq", [0, 1, 2**31 + 5, 2**32 - 1, 123_456])
@pytest.mark.parametrize("scale,quality", [(1.0, 95), (0.5, 60), (0.37, 40), (1.6, 75)])
def test_the_tick_reads_back_after_scaling_and_jpeg(rig, seq, scale, quality):
    rgb = RigPainter(rig, (640, 480)).frame(0.1, 0.2, 0.3, seq, 1.0)
    w, h = int(640 * scale), int(480 * scale)
    buf = io.BytesIO()
    Image.fromarray(rgb).resize((w, h), Image.BILINEAR).save(buf, "JPEG", quality=quality)
    assert read(np.asarray(Image.open(buf))) == seq


@pytest.mark.parametrize("bit", range(2, CELLS - 1))
def test_a_flipped_cell_is_caught_by_parity(bit):
    rgb = np.full((120, 360, 3), 128, np.uint8)
    burn(rgb, 0xA5A5_0F0F)
    edges = np.linspace(0, 360, CELLS + 1).round().astype(int)
    sh = int(round(120 * 0.08))
    c = cells(0xA5A5_0F0F)[bit]
    rgb[:sh, edges[bit]:edges[bit + 1]] = 255 if c else 0
    assert read(rgb) is None


@pytest.mark.parametrize("img", [np.zeros((48, 64, 3), np.uint8), np.full((48, 64, 3), 255, np.uint8),
                                 np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)])
def test_a_frame_without_a_strip_reads_as_none(img):
    assert read(img) is None


@pytest.mark.parametrize("p,e,lam", [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0), (-0.5, 0.4, -2.5)])
def test_the_drawing_keeps_the_rig_file_lengths(rig, p, e, lam):
    pts = rig_points(rig, p, e, lam)
    assert np.linalg.norm(pts["head"] - pts["pivot"]) == pytest.approx(rig.l_h)
    assert np.linalg.norm(pts["counterweight"] - pts["pivot"]) == pytest.approx(rig.l_c)
    assert np.linalg.norm(pts["front"] - pts["back"]) == pytest.approx(2 * rig.l_p)
    assert pts["head"][2] - pts["pivot"][2] == pytest.approx(rig.l_h * np.sin(e))       # e lifts the head
    assert (pts["front"] - pts["back"])[2] == pytest.approx(2 * rig.l_p * np.sin(p) * np.cos(e))


@pytest.mark.parametrize("t", [0.0, 0.002, 12.345678, 86_400.5])
def test_images_round_trip_with_the_loop_time(t):
    data = bc.encode_image(b"\xff\xd8jpeg", t)
    img = bc.decode_image(data)
    assert (img.format, img.frame_id, img.data) == ("jpeg", "camera", b"\xff\xd8jpeg")
    assert img.t == pytest.approx(t, abs=1e-9)
    assert bc.image_time(data) == pytest.approx(t, abs=1e-9)


@pytest.mark.parametrize("data,why", [
    (b"\x0a\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01", "varint"),
    (b"\x12\x10abc", "past the end"),
    (b"\x0d\x00\x00\x00\x00", "wire type 5"),
    (b"\x08\x01", "field 1"),
    (b"\x2a\x01x", "field 5"),
    (b"\x0a\x02\x18\x01", "timestamp"),
    (b"\x1a\x02\xff\xfe", "not text"),
    (b"\x12" + b"\x80\x80\x80\x02" + b"x" * 10, "past the end"),
])
def test_hostile_image_bytes_are_refused(data, why):
    with pytest.raises(MessageError, match=why):
        bc.decode_image(data)
    assert bc.image_time(data) is None


def test_an_oversized_image_is_refused_before_parsing():
    with pytest.raises(MessageError, match="exceeds"):
        bc.decode_image(b"\x12" + b"\x00" * bc.MAX_IMAGE_BYTES)


def _status(**kw) -> bytes:
    base = {"fps": 30.0, "width": 640, "height": 480, "url": "http://127.0.0.1:8090", "source": "test", "error": ""}
    return json.dumps(base | kw).encode()


def test_a_good_status_parses():
    st = bc.parse_status(_status())
    assert (st.fps, st.width, st.height, st.url) == (30.0, 640, 480, "http://127.0.0.1:8090")


@pytest.mark.parametrize("kw,why", [
    ({"url": 'http://x"><script>alert(1)</script>'}, "plain"),
    ({"url": "javascript:alert(1)"}, "plain"),
    ({"url": "http://x/?a=1&b=2"}, "plain"),
    ({"url": "http://" + "a" * 300}, "at most"),
    ({"fps": -1}, "fps"), ({"fps": True}, "fps"), ({"width": 1e9}, "width"), ({"height": "480"}, "height"),
    ({"error": "x" * 400}, "error"), ({"source": ["x"]}, "source"),
])
def test_hostile_status_is_refused(kw, why):
    with pytest.raises(MessageError, match=why):
        bc.parse_status(_status(**kw))


@pytest.mark.parametrize("data,why", [(b"[1]", "object"), (b"{" * 50, "deeper"), (b"x" * 5000, "exceeds"),
                                      (b'{"fps": NaN}', "finite")])
def test_malformed_status_is_refused(data, why):
    with pytest.raises(MessageError, match=why):
        bc.parse_status(data)


SECRET = b"k" * 32


def _parts(query: str) -> dict[str, str]:
    return dict(kv.split("=", 1) for kv in query.split("&"))


def test_a_signed_link_opens_its_rig_until_it_expires():
    q = _parts(bc.signed_query(SECRET, "default", now=1000.0))
    assert bc.check_signed(SECRET, "default", q["exp"], q["sig"], now=1000.0) == ""
    assert bc.check_signed(SECRET, "default", q["exp"], q["sig"], now=1000.0 + bc.TOKEN_TTL_S + 1) == "the link expired"


@pytest.mark.parametrize("change,why", [
    (lambda q: (q["exp"], "0" * 64), "does not match"),
    (lambda q: (str(int(q["exp"]) + 1), q["sig"]), "does not match"),
    (lambda q: ("-5", q["sig"]), "expiry"),
    (lambda q: ("9" * 13, q["sig"]), "expiry"),
    (lambda q: (q["exp"], q["sig"][:-1]), "signature"),
    (lambda q: ("", ""), "expiry"),
])
def test_forged_or_malformed_links_are_refused(change, why):
    q = _parts(bc.signed_query(SECRET, "default", now=1000.0))
    exp, sig = change(q)
    assert why in bc.check_signed(SECRET, "default", exp, sig, now=1000.0)


def test_a_link_is_for_one_rig_one_secret_and_a_short_life():
    q = _parts(bc.signed_query(SECRET, "default", now=1000.0))
    assert "does not match" in bc.check_signed(SECRET, "other", q["exp"], q["sig"], now=1000.0)
    assert "does not match" in bc.check_signed(b"x" * 32, "default", q["exp"], q["sig"], now=1000.0)
    far = _parts(bc.signed_query(SECRET, "default", now=1000.0, ttl=86_400))
    assert "longer" in bc.check_signed(SECRET, "default", far["exp"], far["sig"], now=1000.0)


def test_the_secret_is_made_once_private_and_shared(tmp_path):
    path = tmp_path / "sub" / "camera.key"
    a = bc.load_secret(path)
    assert len(a) == 32 and bc.load_secret(path) == a
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    path.write_text("not a secret")
    with pytest.raises(OSError, match="does not hold"):
        bc.load_secret(path)
    with pytest.raises(FileNotFoundError):
        bc.load_secret(tmp_path / "none", create=False)
