"""No other web page can drive the rig: the console's websocket refuses foreign origins.

Measured before: a websocket opened from another origin found Arm and KILL and pressed them.
Here a real Chromium page served from another origin tries, and a raw client forging ``Origin``.
"""

from __future__ import annotations

import http.server
import threading

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from app.web.origin import allowed_origins, normalise

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def console(public_console):
    """The port of a console (on the shared lab) whose public origin is https://heli.example.org."""
    return public_console.port


@pytest.mark.parametrize("origin,ok", [
    (None, True),                                   # not a browser page: tools and tests
    ("http://127.0.0.1:{port}", True),
    ("http://localhost:{port}", True),
    ("https://heli.example.org", True),             # the public address behind a proxy
    ("https://heli.example.org:443", True),
    ("http://evil.example", False),
    ("http://127.0.0.1:{other}", False),            # another local page
    ("https://heli.example.org.evil.example", False),
    ("null", False),                                # a sandboxed or file:// page
])
def test_the_websocket_opens_only_for_the_console_s_own_origins(console, origin, ok):
    origin = origin.format(port=console, other=console + 1) if origin else None
    url = f"ws://127.0.0.1:{console}"
    if ok:
        with connect(url, origin=origin, subprotocols=[SUBPROTOCOL], open_timeout=5) as ws:
            assert ws.recv(timeout=5)            # viser starts talking
    else:
        with pytest.raises(InvalidStatus) as err:
            connect(url, origin=origin, subprotocols=[SUBPROTOCOL], open_timeout=5)
        assert err.value.response.status_code == 403


def test_a_page_of_another_origin_cannot_open_the_console_in_a_real_browser(console, tmp_path, browser):
    page_html = (f"<script>const ws = new WebSocket('ws://127.0.0.1:{console}', '{SUBPROTOCOL}');"
                 "ws.onopen = () => document.title = 'OPENED';"
                 "ws.onerror = () => document.title = 'REFUSED';</script>")
    (tmp_path / "index.html").write_text(page_html)
    handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path), **k)  # noqa: E731
    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    ctx = browser.new_context()
    try:
        page = ctx.new_page()
        page.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
        page.wait_for_function("document.title !== ''", timeout=10000)
        title = page.title()
    finally:
        ctx.close()
        evil.shutdown()
    assert title == "REFUSED"


def test_origins_are_compared_in_their_normal_form():
    assert normalise("HTTPS://Heli.Example.org:443/path?x") == "https://heli.example.org"
    assert normalise("http://[::1]:8080") == "http://[::1]:8080"
    assert normalise("javascript:alert(1)") == "" and normalise("null") == ""
    assert allowed_origins("127.0.0.1", 8080) == {"http://127.0.0.1:8080", "http://localhost:8080"}
