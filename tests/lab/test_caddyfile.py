"""The lab's one address: the Caddyfile built from a lab file routes every rig's console and the lobby,
no rig's route catches another's (rig1 and rig10), and Caddy (Debian's) runs it as written, over https
with its own CA in the lab's data folder too."""

from __future__ import annotations

import http.client
import subprocess
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from backend.lab.config import load_lab
from backend.lab.plan import demo_lab_file
from backend.lab.proxy import (caddyfile, listen_address, public_console_urls, public_replay_urls, site_address,
                               write_caddyfile)
from tests import tiers
from tests.labproc import reserve_port, reserve_ports, wait_for

RIGS = 11              # rig1 ... rig11: rig1's route must take neither rig10's nor rig11's paths
REPLAYS = 2            # the lab file's default replay slots, on the ports after the consoles'


def demo(tmp_path, rigs: int = RIGS, **settings):
    return load_lab(demo_lab_file(rigs, tmp_path, "tcp/127.0.0.1:7447", lobby_port=settings.pop("lobby", 8080),
                                  console_port=settings.pop("consoles", 8081),
                                  settings={"proxy_port": 8443, **settings}))


def test_every_rig_gets_its_own_route_to_its_own_console(tmp_path):
    lab = demo(tmp_path)
    text = caddyfile(lab)
    for i in range(RIGS):
        name = f"rig{i + 1}"
        assert f"\t@rig{i} path /rig/{name} /rig/{name}/*\n" in text             # the websocket's path and the page's
        block = text.split(f"\thandle @rig{i} {{\n", 1)[1].split("\n\t}\n", 1)[0]
        assert f"uri strip_prefix /rig/{name}\n" in block and block.endswith(f"reverse_proxy 127.0.0.1:{8081 + i}")
        assert f"redir @rig{i}_page /rig/{name}/ 308" in block
    assert text.rstrip().endswith("handle {\n\t\treverse_proxy 127.0.0.1:8080\n\t}\n}")      # the lobby, last
    assert "tls internal" not in text and "\tauto_https off\n" in text and "\tadmin off\n" in text
    assert f'storage file_system "{lab.data / "caddy"}"' in text
    assert lab.public_url == "http://127.0.0.1:8443" and site_address(lab) == "http://127.0.0.1:8443"
    assert listen_address(lab) == ("127.0.0.1", 8443)                           # a loopback lab stays on loopback
    assert public_console_urls(lab)["rig10"] == "http://127.0.0.1:8443/rig/rig10/"
    for n in range(1, REPLAYS + 1):                                            # the replay slots after them
        block = text.split(f"\thandle @replay{n} {{\n", 1)[1].split("\n\t}\n", 1)[0]
        assert block.endswith(f"reverse_proxy 127.0.0.1:{8081 + RIGS + n - 1}") and f"strip_prefix /replay/{n}\n" in block
    assert public_replay_urls(lab) == [f"http://127.0.0.1:8443/replay/{n}/" for n in range(1, REPLAYS + 1)]


def test_tls_and_a_public_name_make_an_https_site_on_every_interface(tmp_path):
    lab = demo(tmp_path, 2, proxy_tls=True)
    assert lab.public_url == "https://127.0.0.1:8443" and "\ttls internal\n" in caddyfile(lab)
    text = (tmp_path / "lab.toml").read_text().replace("proxy_tls = true", 'proxy_tls = true\n'
                                                       'public_url = "https://heli.example.org"')
    (tmp_path / "lab.toml").write_text(text)
    lab = load_lab(tmp_path / "lab.toml")
    assert lab.public_url == "https://heli.example.org"        # what students type: Caddy's port behind a NAT
    assert site_address(lab) == "https://heli.example.org:8443" and listen_address(lab) == ("", 8443)
    assert "\tbind " not in caddyfile(lab) and "disable_redirects" in caddyfile(lab)
    assert caddyfile(lab, "0.0.0.0").count("reverse_proxy 127.0.0.1:") == 3 + REPLAYS   # a wildcard bind: loopback


def test_a_data_folder_a_caddyfile_cannot_carry_is_refused(tmp_path):
    from backend.lab.proxy import ProxyError

    lab = demo(tmp_path / 'say "hi"', 1)
    with pytest.raises(ProxyError) as exc:
        caddyfile(lab)
    assert exc.value.user_facing and "quote" in str(exc.value)


@pytest.mark.parametrize("folder", ["data {$HOME}", "data}"])
def test_a_data_folder_with_a_brace_is_refused(tmp_path, folder):
    from backend.lab.proxy import ProxyError

    with pytest.raises(ProxyError, match="brace"):
        caddyfile(demo(tmp_path / folder, 1))


@pytest.mark.parametrize("host", ["127.0.0.1 }\n\thandle {", "fe80::1%x", "{$HOST}", ""])
def test_a_consoles_address_that_is_no_address_is_refused(tmp_path, host):
    from backend.lab.proxy import ProxyError

    with pytest.raises(ProxyError, match="consoles' address"):
        caddyfile(demo(tmp_path, 1), host)


@pytest.fixture(scope="session")
def caddy_bin(bus_tier):
    """Debian's Caddy (.ci/run installs it): its tests are in the bus tier and fail without it."""
    return tiers.need_tool("caddy", "caddy")


@pytest.mark.parametrize("tls", [False, True])
def test_caddy_reads_the_file_without_a_warning(tmp_path, tls, caddy_bin):
    lab = demo(tmp_path, 3, proxy_tls=tls)
    path = write_caddyfile(lab)
    res = subprocess.run([caddy_bin, "adapt", "--config", str(path), "--adapter", "caddyfile"], capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 0 and '"apps"' in res.stdout, res.stderr
    assert "WARN" not in res.stderr and "not formatted" not in res.stderr, res.stderr


class _Named(BaseHTTPRequestHandler):
    def do_GET(self) -> None:              # noqa: N802 (http.server's name)
        body = f"{self.server.name} {self.path}".encode()          # type: ignore[attr-defined]
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *_: object) -> None:
        pass


@pytest.fixture(scope="module")
def caddy(tmp_path_factory, caddy_bin):
    """Caddy on the demo lab's file, with a small web server answering its own name on each console's
    port and the lobby's."""
    tmp = tmp_path_factory.mktemp("caddy-lab")
    lobby, port, consoles = reserve_port(), reserve_port(), reserve_ports(RIGS + REPLAYS)[0]
    lab = demo(tmp, lobby=lobby, consoles=consoles, proxy_port=port)
    servers = []
    pages = [("lobby", lobby)] + [(f"rig{i + 1}", consoles + i) for i in range(RIGS)]
    for name, p in pages + [(f"replay{n}", consoles + RIGS + n - 1) for n in range(1, REPLAYS + 1)]:
        srv = ThreadingHTTPServer(("127.0.0.1", p), _Named)
        srv.name = name                                           # type: ignore[attr-defined]
        threading.Thread(target=srv.serve_forever, args=(0.05,), daemon=True).start()
        servers.append(srv)
    proc = subprocess.Popen([caddy_bin, "run", "--config", str(write_caddyfile(lab)), "--adapter", "caddyfile"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={"PATH": "/usr/bin:/bin", "HOME": str(tmp), "XDG_CONFIG_HOME": str(tmp / "cfg")})
    try:
        wait_for(lambda: not _free(port) or proc.poll() is not None, 30, "caddy")
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        yield port
    finally:
        proc.terminate()
        proc.wait(10)
        for srv in servers:
            srv.shutdown()
            srv.server_close()


def _taken(port: int) -> bool:
    return not _free(port)


def _free(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def get(port: int, path: str, **headers: str) -> tuple[int, str, str]:
    """(status, body, Location) of ``GET path`` through the proxy."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request("GET", path, headers=headers)
        r = conn.getresponse()
        return r.status, r.read().decode(), r.getheader("Location") or ""
    finally:
        conn.close()


@pytest.mark.parametrize("path,answer", [
    ("/rig/rig1/", "rig1 /"),
    ("/rig/rig1/assets/index.js", "rig1 /assets/index.js"),
    ("/rig/rig10/", "rig10 /"),
    ("/rig/rig10/x", "rig10 /x"),
    ("/rig/rig11/", "rig11 /"),
    ("/", "lobby /"),
    ("/assets/index.js", "lobby /assets/index.js"),
    ("/rig1/", "lobby /rig1/"),                # the lobby's own paths stay the lobby's
    ("/replay/1/", "replay1 /"),
    ("/replay/2/assets/x.js", "replay2 /assets/x.js"),
])
def test_each_path_reaches_its_own_server_with_the_prefix_taken_off(caddy, path, answer):
    assert get(caddy, path)[:2] == (200, answer)


def test_the_websocket_path_reaches_its_console_and_a_bare_page_path_gets_its_slash(caddy):
    # a console's page at /rig/rig1/ opens its websocket at /rig/rig1 (no slash)
    status, body, _ = get(caddy, "/rig/rig1", Upgrade="websocket", Connection="Upgrade")
    assert body.startswith("rig1 ") and "rig10" not in body, (status, body)
    assert get(caddy, "/rig/rig10", Upgrade="websocket", Connection="Upgrade")[1].startswith("rig10 ")
    assert get(caddy, "/rig/rig1")[0::2] == (308, "/rig/rig1/")     # typed by hand: the page's own folder
    assert get(caddy, "/rig/rig10")[0::2] == (308, "/rig/rig10/")
    assert get(caddy, "/replay/2", Upgrade="websocket", Connection="Upgrade")[1].startswith("replay2 ")
    assert get(caddy, "/replay/1")[0::2] == (308, "/replay/1/")


@pytest.mark.parametrize("path", ["/rig/rig12/", "/rig/rig1x/", "/rig/", "/rig", "/rig/rig1-/a", "/replay/3/",
                                  "/replay/", "/replay/10/"])
def test_a_path_of_no_rig_or_slot_of_the_lab_is_not_found(caddy, path):
    status, body, _ = get(caddy, path)
    assert status == 404 and "no such page" in body, (status, body)


def test_with_tls_the_page_comes_over_https_signed_by_caddys_ca_in_the_data_folder(tmp_path, caddy_bin):
    import ssl
    import urllib.request

    console, port = reserve_port(), reserve_port()
    lab = demo(tmp_path, 1, lobby=reserve_port(), consoles=console, proxy_port=port, proxy_tls=True)
    srv = ThreadingHTTPServer(("127.0.0.1", console), _Named)
    srv.name = "rig1"                                             # type: ignore[attr-defined]
    threading.Thread(target=srv.serve_forever, args=(0.05,), daemon=True).start()
    proc = subprocess.Popen([caddy_bin, "run", "--config", str(write_caddyfile(lab)), "--adapter", "caddyfile"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "XDG_CONFIG_HOME": str(tmp_path)})
    root = lab.data / "caddy" / "pki" / "authorities" / "local" / "root.crt"
    try:
        wait_for(lambda: (root.exists() and not _free(port)) or proc.poll() is not None, 30, "caddy's CA")
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        ctx = ssl.create_default_context(cafile=str(root))
        url = public_console_urls(lab)["rig1"]
        assert url == f"https://127.0.0.1:{port}/rig/rig1/"
        with urllib.request.urlopen(url, context=ctx, timeout=10) as r:
            assert r.read().decode() == "rig1 /"
    finally:
        proc.terminate()
        proc.wait(10)
        srv.shutdown()
        srv.server_close()


def test_caddy_dies_with_a_killed_lab_proxy(tmp_path, caddy_bin):
    """``helilab lab proxy`` killed outright (SIGKILL: no clean stop) takes its Caddy with it, so the
    lab's port is free for the next start."""
    import signal as sig

    from tests.labproc import helilab

    port = reserve_port()
    lab = demo(tmp_path, 1, lobby=reserve_port(), consoles=reserve_port(), proxy_port=port)
    proc = helilab("lab", "proxy", "--lab", str(lab.path))
    try:
        wait_for(lambda: _taken(port) or proc.poll() is not None, 30, "caddy on the lab's port")
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        proc.send_signal(sig.SIGKILL)
        proc.wait(10)
        wait_for(lambda: _free(port), 10, "caddy gone with its parent")
    finally:
        if proc.poll() is None:
            proc.kill()
