"""Deploying for a class: Caddy (Debian's package) with its internal CA in front of the console.

The console keeps binding to 127.0.0.1; Caddy terminates TLS and proxies the page and its
websocket. Chromium opens ``https://localhost:<port>`` and the console works through it.
"""

from __future__ import annotations

import socket
import ssl
import subprocess
import urllib.request

import pytest

from tests.labproc import wait_for
from tests.tiers import need_tool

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
def proxied(tmp_path_factory, lab, public_console):
    """Caddy in front of the shared lab's public console (its own process: only this module needs
    a proxy): (https port, Caddy's root certificate, the lab's client)."""
    caddy = need_tool("caddy", "caddy")
    d = tmp_path_factory.mktemp("caddy")
    https_port = public_console.https_port
    (d / "Caddyfile").write_text(CADDYFILE.format(data=d / "data", https_port=https_port,
                                                  console_port=public_console.port))
    proxy = subprocess.Popen([caddy, "run", "--config", str(d / "Caddyfile"), "--adapter", "caddyfile"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        def up() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", https_port)) == 0

        wait_for(up, 30, "caddy")
        root = d / "data" / "pki" / "authorities" / "local" / "root.crt"
        wait_for(root.exists, 30, "caddy's internal CA")
        yield https_port, root, lab.client
    finally:
        proxy.terminate()
        proxy.wait(10)


def test_the_certificate_chains_to_caddy_s_internal_ca(proxied):
    port, root, _ = proxied
    ctx = ssl.create_default_context(cafile=str(root))
    wait_for(lambda: _fetch(ctx, port) == 200, 30, "the console through the proxy")


def _fetch(ctx: ssl.SSLContext, port: int) -> int:
    try:
        return urllib.request.urlopen(f"https://localhost:{port}/", context=ctx, timeout=2).status
    except OSError:
        return 0


def test_chromium_flies_the_console_through_https(lab, proxied, browser):
    from tests.app.conftest import open_console

    port, _, client = proxied
    # Caddy's internal CA is not in Chromium's store; the chain itself is checked above. The page
    # resumes the pilot's session of the lab's own console (when there is one) as a reload would
    page = open_console(browser, f"https://localhost:{port}/", ignore_https_errors=True, session_of=lab.url)
    try:
        assert page.url.startswith("https://")
        # telemetry reached the page (the shared rig is disarmed, or killed by the test before)
        page.locator('[data-badge="disarmed"], [data-badge="killed"]').first.wait_for(timeout=30000)
        page.get_by_role("button", name="Arm", exact=True).click()            # and commands reach the rig
        wait_for(lambda: client.latest().armed, 10, "armed through the proxy")
        page.get_by_role("button", name="KILL").click()
        wait_for(lambda: not client.latest().armed, 10, "killed through the proxy")
    finally:
        page.context.close()
