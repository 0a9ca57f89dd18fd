"""The camera page's reverse-proxy route (docs/admins/camera.md), run as written: Caddy (Debian's package, its
internal CA) serves the console's origin and hands ``/camera/*`` to the camera service, which
says so in its status; the signed player, a frame and the MJPEG stream come through it, an
unsigned request is refused through it too."""

from __future__ import annotations

import json
import socket
import ssl
import subprocess
import urllib.error
import urllib.request

import pytest

from backend.bus import camera as bc
from backend.bus.keys import RigKeys
from tests import tiers
from tests.labproc import Client, reserve_port, helilab, stop, wait_for
from tests.labproc import router as start_router

CADDYFILE = """{{
	admin off
	skip_install_trust
	auto_https disable_redirects
	storage file_system {data}
}}
https://localhost:{https_port} {{
	tls internal
	handle_path /camera/* {{
		reverse_proxy 127.0.0.1:{camera_port}
	}}
	reverse_proxy 127.0.0.1:{console_port}
}}
"""


@pytest.fixture(scope="module")
def proxied(tmp_path_factory, bus_tier):
    caddy = tiers.need_tool("caddy", "caddy")
    d = tmp_path_factory.mktemp("caddy")
    camera_port, https_port = reserve_port(), reserve_port()
    public = f"https://localhost:{https_port}/camera"
    router, ep = start_router()
    cam = helilab("camera", "--connect", ep, "--source", "test", "--port", str(camera_port), "--public-url", public,
                  "--data", str(d))
    (d / "Caddyfile").write_text(CADDYFILE.format(data=d / "data", https_port=https_port, camera_port=camera_port,
                                                  console_port=reserve_port()))
    proxy = subprocess.Popen([caddy, "run", "--config", str(d / "Caddyfile"), "--adapter", "caddyfile"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = Client(ep, telemetry=False)
    statuses: list = []
    sub = client.session.declare_subscriber(RigKeys("default").camera_status,
                                            lambda s: statuses.append(json.loads(s.payload.to_bytes())))
    try:
        def up() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", https_port)) == 0

        wait_for(up, 30, "caddy")
        root = d / "data" / "pki" / "authorities" / "local" / "root.crt"
        wait_for(root.exists, 30, "caddy's internal CA")
        wait_for(lambda: statuses, 30, "the camera's status")
        yield public, ssl.create_default_context(cafile=str(root)), statuses, bc.load_secret(d / bc.SECRET_FILE)
    finally:
        sub.undeclare()
        client.close()
        proxy.terminate()
        proxy.wait(10)
        for p in (cam, router):
            stop(p)


def fetch(url: str, ctx: ssl.SSLContext, timeout: float = 5.0) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, context=ctx, timeout=timeout) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), ""


def test_the_camera_names_its_public_address(proxied):
    public, _, statuses, _ = proxied
    assert statuses[-1]["url"] == public


def test_the_signed_player_and_a_frame_come_through_the_proxy(proxied):
    public, ctx, _, secret = proxied
    q = bc.signed_query(secret, "default")
    code, body, ctype = fetch(f"{public}/player?{q}", ctx)
    # the player asks for its streams by relative URL, so they come through the same route
    assert code == 200 and ctype.startswith("text/html") and b'"mjpeg" + q' in body
    wait_for(lambda: fetch(f"{public}/frame.jpg?{q}", ctx)[0] == 200, 20, "a frame through the proxy")
    code, body, ctype = fetch(f"{public}/frame.jpg?{q}", ctx)
    assert ctype == "image/jpeg" and body[:2] == b"\xff\xd8"


def test_the_mjpeg_stream_comes_through_the_proxy(proxied):
    public, ctx, _, secret = proxied
    q = bc.signed_query(secret, "default")
    with urllib.request.urlopen(f"{public}/mjpeg?{q}", context=ctx, timeout=10) as r:
        assert r.headers["Content-Type"].startswith("multipart/x-mixed-replace")
        got = b""
        while got.count(b"Content-Type: image/jpeg") < 5:
            got += r.read1(65536)


@pytest.mark.parametrize("path", ["player", "mjpeg", "frame.jpg"])
def test_unsigned_requests_are_refused_through_the_proxy(proxied, path):
    public, ctx, _, _ = proxied
    code, body, _ = fetch(f"{public}/{path}?rig=default", ctx)
    assert code == 403 and b"refused" in body
