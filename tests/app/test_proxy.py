"""Deploying for a class: Caddy (Debian's package) with its internal CA in front of the console.

The console keeps binding to 127.0.0.1; Caddy terminates TLS and proxies the page and its
websocket. Chromium opens ``https://localhost:<port>`` and the console works through it.
"""

from __future__ import annotations

import shutil
import socket
import ssl
import subprocess
import urllib.request

import pytest

from tests.labproc import Client, free_port, helilab, stop, wait_for
from tests.labproc import router as start_router

CADDYFILE = """{{
	admin off
	skip_install_trust
	auto_https disable_redirects
	storage file_system {data}
}}
https://localhost:{https_port} {{
	tls internal
	reverse_proxy 127.0.0.1:{console_port}
}}
"""


@pytest.fixture(scope="module")
def proxied(tmp_path_factory):
    caddy = shutil.which("caddy")
    if caddy is None:
        pytest.fail("no caddy: .ci/run installs Debian's caddy package (apt-get install caddy)", pytrace=False)
    d = tmp_path_factory.mktemp("caddy")
    console_port, https_port = free_port(), free_port()
    router, ep = start_router()
    backend = helilab("backend", "--connect", ep)
    ui = helilab("ui", "--connect", ep, "--port", str(console_port),
                 "--public-origin", f"https://localhost:{https_port}")
    (d / "Caddyfile").write_text(CADDYFILE.format(data=d / "data", https_port=https_port, console_port=console_port))
    proxy = subprocess.Popen([caddy, "run", "--config", str(d / "Caddyfile"), "--adapter", "caddyfile"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = Client(ep)
    try:
        client.wait_alive()

        def up() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", https_port)) == 0

        wait_for(up, 30, "caddy")
        root = d / "data" / "pki" / "authorities" / "local" / "root.crt"
        wait_for(root.exists, 30, "caddy's internal CA")
        yield https_port, root, client
    finally:
        client.close()
        proxy.terminate()
        proxy.wait(10)
        for p in (ui, backend, router):
            stop(p)


def test_the_certificate_chains_to_caddy_s_internal_ca(proxied):
    port, root, _ = proxied
    ctx = ssl.create_default_context(cafile=str(root))
    wait_for(lambda: _fetch(ctx, port) == 200, 30, "the console through the proxy")


def _fetch(ctx: ssl.SSLContext, port: int) -> int:
    try:
        return urllib.request.urlopen(f"https://localhost:{port}/", context=ctx, timeout=2).status
    except OSError:
        return 0


def test_chromium_flies_the_console_through_https(proxied, browser):
    from tests.app.conftest import open_console

    port, _, client = proxied
    # Caddy's internal CA is not in Chromium's store; the chain itself is checked above
    page = open_console(browser, f"https://localhost:{port}/", ignore_https_errors=True)
    try:
        assert page.url.startswith("https://")
        page.locator('[data-badge="disarmed"]').first.wait_for(timeout=30000)   # telemetry reached the page
        page.get_by_role("button", name="Arm", exact=True).click()            # and commands reach the rig
        wait_for(lambda: client.latest().armed, 10, "armed through the proxy")
        page.get_by_role("button", name="KILL").click()
        wait_for(lambda: not client.latest().armed, 10, "killed through the proxy")
    finally:
        page.context.close()
