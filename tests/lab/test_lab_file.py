"""The lab file: a sound file loads as written; every kind of problem gets its own message naming the
line and the entry, and ``helilab lab check`` exits 2 on any."""

from __future__ import annotations

from pathlib import Path

import pytest

from backend.cli.main import main
from backend.lab.config import LabFileError, check_lab, load_lab
from backend.lab.schema import TABLES

GOOD = """\
[lab]
name = "ttk4115"
lobby = "lobby"
lobby_port = 8080
data = "data"

[[hosts]]
name = "lobby"
address = "10.0.0.1"

[[hosts]]
name = "pc1"
address = "10.0.0.11"

[[hosts]]
name = "pc2"
address = "10.0.0.12"

[[routers]]
host = "lobby"
listen = ["tcp/10.0.0.1:7447"]

[[routers]]
host = "pc1"
listen = ["tcp/10.0.0.11:7447"]

[[routers]]
host = "pc2"
listen = ["tcp/0.0.0.0:7447"]

[[links]]
from = "pc1"
to = "lobby"

[[links]]
from = "pc2"
to = "lobby"
endpoint = "tcp/10.0.0.1:7447"

[[rigs]]
name = "heli1"
host = "pc1"
plant = "hil"

[[rigs]]
name = "heli2"
host = "pc2"
rig = "default"
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "lab.toml"
    p.write_text(text)
    return p


def problems(tmp_path: Path, text: str) -> list[str]:
    path = write(tmp_path, text)
    lab, found = check_lab(path)
    assert lab is None and found, "a bad file passed"
    return [p.text("lab.toml") for p in found]


def test_a_sound_lab_file_loads_as_written(tmp_path):
    lab = load_lab(write(tmp_path, GOOD))
    assert lab.name == "ttk4115" and lab.lobby == "lobby" and set(lab.hosts) == {"lobby", "pc1", "pc2"}
    assert [r.name for r in lab.rigs] == ["heli1", "heli2"] and lab.rigs[0].plant == "hil"
    assert lab.rigs[1].plant == "sim"                            # the default, written once in the schema
    assert lab.data == (tmp_path / "data").resolve() and lab.access.parent == lab.data
    assert lab.uplinks("pc1")[0].endpoint == "tcp/10.0.0.1:7447"   # the lobby router's first endpoint
    assert lab.endpoint_of("pc2") == "tcp/127.0.0.1:7447"          # a wildcard is reached on loopback
    assert lab.rigs_on("pc1") == (lab.rigs[0],)
    assert (lab.replay_port, lab.replays, lab.replay_idle_s) == (8083, 2, 120.0)   # after the consoles 8081, 8082


def test_every_entry_of_the_schema_has_a_kind_the_checks_know(tmp_path):
    from backend.lab.schema import check_value

    for _, (_, entries) in TABLES.items():
        for e in entries:
            check_value(e, e.default if e.default is not None else "")   # raises on an unknown kind


def _with(old: str, new: str) -> str:
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


@pytest.mark.parametrize("text,line,where,words", [
    (_with('plant = "hil"', 'plant = "magic"'), 43, "rigs[0].plant", "one of sim, zenoh, hil"),
    (_with('lobby_port = 8080', 'lobby_port = 70000'), 4, "lab.lobby_port", "[1, 65535]"),
    (_with('lobby_port = 8080', 'lobby_port = "8080"'), 4, "lab.lobby_port", "integer"),
    (_with('lobby_port = 8080', 'lobby_port = true'), 4, "lab.lobby_port", "integer"),
    (_with('name = "heli2"', 'name = "heli1"'), 46, "rigs[1].name", "again"),
    (_with('name = "pc2"', 'name = "pc1"'), 16, "hosts[2].name", "again"),
    (_with('host = "pc2"\nrig', 'host = "pc9"\nrig'), 47, "rigs[1].host", "no host 'pc9'"),
    (_with('to = "lobby"', 'to = "nowhere"'), 33, "links[0].to", "no router on host 'nowhere'"),
    (_with('from = "pc1"', 'from = "lobby"'), 31, "links[0]", "linked to itself"),
    (_with('listen = ["tcp/10.0.0.11:7447"]', 'listen = ["tcp/10.0.0.11"]'), 25, "routers[1].listen", "not an endpoint"),
    (_with('listen = ["tcp/10.0.0.11:7447"]', 'listen = ["ftp/10.0.0.11:7447"]'), 25, "routers[1].listen", "PROTOCOL"),
    (_with('listen = ["tcp/10.0.0.11:7447"]', 'listen = ["tcp/10.0.0.11:99999"]'), 25, "routers[1].listen", "port"),
    (_with('listen = ["tcp/10.0.0.11:7447"]', 'listen = ["tcp/10.9.9.9:7447"]'), 25, "routers[1].listen", "not on host pc1"),
    (_with('listen = ["tcp/10.0.0.11:7447"]', 'listen = []'), 25, "routers[1].listen", "1 to 16"),
    (_with('address = "10.0.0.11"', 'address = "10.0.0.300"'), 13, "hosts[1].address", "neither"),
    (_with('name = "ttk4115"', 'name = "TTK 4115"'), 2, "lab.name", "lowercase"),
    (_with('name = "ttk4115"', 'name = "ttk4115\\n"'), 2, "lab.name", "lowercase"),
    (_with('address = "10.0.0.11"', 'address = "pc1.lab\\n"'), 13, "hosts[1].address", "neither"),
    (_with('address = "10.0.0.11"', 'address = "fe80::1%x }"'), 13, "hosts[1].address", "zone"),
    (_with('name = "ttk4115"\n', ''), 1, "lab.name", "missing"),
    (_with('[lab]\n', '[lab]\ncolour = "red"\n'), 2, "lab.colour", "unknown entry"),
    (_with('data = "data"', 'data = "data"\n\n[lobby_page]\nx = 1'), 7, "lobby_page", "unknown table"),
    (_with('rig = "default"', 'rig = "no-such-rig"'), 48, "rigs[1].rig", "rig file not found"),
    (_with('rig = "default"', 'rig = "missing.toml"'), 48, "rigs[1].rig", "rig file not found"),
    (_with('endpoint = "tcp/10.0.0.1:7447"', 'endpoint = 7447'), 38, "links[1].endpoint", "endpoint string"),
])
def test_each_problem_names_its_line_and_entry(tmp_path, text, line, where, words):
    found = problems(tmp_path, text)
    hits = [f for f in found if f"{where}:" in f]
    assert hits, found
    assert any(words in f for f in hits), hits
    if line is not None:
        assert any(f.startswith(f"lab.toml:{line}: ") for f in hits), hits


LEASE = ("slot_min", "idle_s", "grace_s", "claim_s")


def _lab_entry(text: str) -> str:
    """GOOD with ``text`` (one or more ``key = value`` lines) at the end of its [lab] table (line 6 on)."""
    return _with('data = "data"', f'data = "data"\n{text}')


@pytest.mark.parametrize("text,want", [
    ("slot_min = 45", {"slot_min": 45.0}),
    ("slot_min = 1440.0\nidle_s = 86400\ngrace_s = 86400.0\nclaim_s = 86400", {"slot_min": 1440.0,
                                                                               "idle_s": 86400.0}),
    ("slot_min = 0.5\nidle_s = 0.001\ngrace_s = 1e-3\nclaim_s = 0.01", {"idle_s": 0.001, "claim_s": 0.01}),
    ("grace_s = 90\nclaim_s = 30", {"grace_s": 90.0, "claim_s": 30.0}),   # the claim period is then 90 s
])
def test_the_lease_settings_load_as_written_and_the_lease_authority_takes_them(tmp_path, text, want):
    from backend.access.leases import LeasePolicy

    lab = load_lab(write(tmp_path, _lab_entry(text)))
    assert {k: getattr(lab, k) for k in want} == want
    policy = LeasePolicy(slot_s=lab.slot_min * 60, idle_s=lab.idle_s, grace_s=lab.grace_s, claim_s=lab.claim_s)
    assert policy.claim_after_s == max(lab.claim_s, lab.grace_s)


@pytest.mark.parametrize("entry,value,words", [
    ("slot_min", "0", "(0, 1440]"),
    ("slot_min", "-5", "(0, 1440]"),
    ("slot_min", "1440.5", "(0, 1440]"),          # more than LeasePolicy's day
    ("idle_s", "0.0", "(0, 86400]"),
    ("idle_s", "86401", "(0, 86400]"),
    ("grace_s", "nan", "finite"),
    ("grace_s", "inf", "finite"),
    ("claim_s", '"60"', "a number"),
    ("claim_s", "true", "a number"),
    ("claim_s", "[60]", "a number"),
])
def test_a_bad_lease_setting_names_its_line_and_entry(tmp_path, entry, value, words):
    found = problems(tmp_path, _lab_entry(f"{entry} = {value}"))
    assert len(found) == 1 and found[0].startswith(f"lab.toml:6: lab.{entry}: ") and words in found[0], found


def test_the_lease_settings_default_to_the_command_lines_and_range_as_the_lease_authority_checks():
    from backend.access.leases import LeasePolicy, PolicyError
    from backend.cli.main import build_parser

    entries = {e.name: e for e in TABLES["lab"][1]}
    access = build_parser().parse_args(["access", "--rig", "r"])
    assert [entries[k].default for k in LEASE] == [access.slot, access.idle, access.grace, access.claim]
    d = LeasePolicy()
    assert [entries[k].default for k in LEASE] == [d.slot_s / 60, d.idle_s, d.grace_s, d.claim_s]
    for k, field in zip(LEASE, ("slot_s", "idle_s", "grace_s", "claim_s")):
        scale = 60.0 if k == "slot_min" else 1.0
        LeasePolicy(**{field: entries[k].hi * scale})                 # the table's top is the policy's
        for outside in (entries[k].hi * scale * 1.0001, entries[k].lo * scale):
            with pytest.raises(PolicyError):
                LeasePolicy(**{field: outside})


@pytest.mark.parametrize("text,url", [
    ("", ""),                                                        # no proxy: every page on its own port
    ("proxy_port = 8443", "http://10.0.0.1:8443"),                  # the lobby host's address
    ("proxy_port = 443\nproxy_tls = true", "https://10.0.0.1"),
    ('proxy_port = 8443\npublic_url = "HTTPS://Heli.Example.org:443/"', "https://heli.example.org"),
    ('proxy_port = 8443\npublic_url = "http://[fd00::1]:8000"', "http://[fd00::1]:8000"),
])
def test_the_labs_one_address(tmp_path, text, url, capsys):
    lab = load_lab(write(tmp_path, _lab_entry(text)))
    assert lab.public_url == url and lab.proxy_port == (8443 if "8443" in text else 443 if text else 0)
    assert main(["lab", "check", str(lab.path)]) == 0
    assert (f"one address {url} (Caddy on port {lab.proxy_port})" in capsys.readouterr().out) is bool(url)


@pytest.mark.parametrize("text,line,where,words", [
    ("proxy_port = 70000", 6, "lab.proxy_port", "[0, 65535]"),
    ("proxy_port = 8080", 6, "lab.proxy_port", "the lobby's port"),
    ("proxy_port = 8082", 6, "lab.proxy_port", "console port of rig 'heli2'"),
    ("console_port = 8079", 4, "lab.lobby_port", "console port of rig 'heli2'"),
    ("console_port = 65535", 6, "lab.console_port", "past 65535"),
    ("proxy_tls = true", 6, "lab.proxy_tls", "only with a proxy"),
    ('public_url = "https://heli.example.org"', 6, "lab.public_url", "only with a proxy"),
    ('proxy_port = 8443\nproxy_tls = true\npublic_url = "http://heli.example.org"', 8, "lab.public_url", "https"),
    ('proxy_port = 8443\npublic_url = "https://heli.example.org/lab"', 7, "lab.public_url", "only the scheme"),
    ('proxy_port = 8443\npublic_url = "heli.example.org"', 7, "lab.public_url", "not an address"),
    ('proxy_port = 8443\npublic_url = "https://heli example.org"', 7, "lab.public_url", "spaces"),
    ('proxy_port = 8443\npublic_url = "https://10.0.0.300"', 7, "lab.public_url", "neither"),
    ('proxy_port = 8443\npublic_url = "https://heli.example.org:0"', 7, "lab.public_url", "port"),
    ("proxy_port = 8443\npublic_url = 8443", 7, "lab.public_url", "address string"),
])
def test_a_bad_proxy_setting_names_its_line_and_entry(tmp_path, text, line, where, words):
    found = problems(tmp_path, _lab_entry(text))
    assert len(found) == 1 and found[0].startswith(f"lab.toml:{line}: {where}: ") and words in found[0], found


@pytest.mark.parametrize("entries,where,words", [
    ("replay_port = 8082", "lab.replay_port", "the replay ports 8082..8083 overlap the consoles' ports 8081..8082"),
    ("replay_port = 8079", "lab.replay_port", "the replay ports 8079..8080 include the lobby's port 8080"),
    ("replay_port = 65535", "lab.replay_port", "the replay ports 65535..65536 go past 65535"),
    ("console_port = 8077\nreplays = 3", "lab.replays", "the replay ports 8079..8081 (right after the consoles) "
                                                       "include the lobby's port"),
    ("replays = 17", "lab.replays", "[0, 16]"),
    ("replay_idle_s = 1.0", "lab.replay_idle_s", "[5, 3600]"),
])
def test_the_replay_slots_ports_are_their_own(tmp_path, entries, where, words):
    found = problems(tmp_path, _with('lobby_port = 8080', 'lobby_port = 8080\n' + entries))
    assert len(found) == 1 and f"{where}: " in found[0] and words in found[0], found


@pytest.mark.parametrize("entries,first,slots", [
    ("replay_port = 9000\nreplays = 16", 9000, 16),
    ("replays = 0\nreplay_port = 8081", 8081, 0),             # no replays: no ports to clash
    ("replay_port = 8090", 8090, 2),
])
def test_replay_slots_clear_of_the_consoles_and_the_lobby_load(tmp_path, entries, first, slots):
    lab = load_lab(write(tmp_path, _with('lobby_port = 8080', 'lobby_port = 8080\n' + entries)))
    assert (lab.replay_port, lab.replays) == (first, slots)


@pytest.mark.parametrize("extra,words", [
    ('\n[[links]]\nfrom = "pc1"\nto = "pc2"\n', "closes a loop"),
    ('\n[[links]]\nfrom = "lobby"\nto = "pc1"\n', "linked already"),
])
def test_links_form_a_tree(tmp_path, extra, words):
    found = problems(tmp_path, GOOD + extra)
    assert len(found) == 1 and words in found[0] and found[0].startswith("lab.toml:50: links[2]"), found


def test_a_router_cut_off_from_the_lab_router_is_named(tmp_path):
    text = GOOD.replace('[[links]]\nfrom = "pc2"\nto = "lobby"\nendpoint = "tcp/10.0.0.1:7447"\n', "")
    found = problems(tmp_path, text)
    assert len(found) == 1 and "routers (host pc2)" in found[0] and "not linked to the lab router" in found[0]


def test_several_problems_each_get_a_message(tmp_path):
    text = _with('plant = "hil"', 'plant = 3').replace('lobby_port = 8080', 'lobby_port = -1')
    text = text.replace('name = "heli2"', 'name = "heli1"')
    found = problems(tmp_path, text)
    assert len(found) == 3, found


@pytest.mark.parametrize("body,words", [
    ("x" * ((1 << 20) + 1), "at most"),
    ("a = " + "[" * 5000 + "]" * 5000, ""),
    ("[lab\nname=", "toml"),
    ("hosts = 3\n", "array of tables"),
    ("[[rigs]]\n" * 70 + 'name = "a"\n', ""),
    ('rigs = [{name = {a = {b = {c = {d = 1}}}}}]\n', "must be a string"),
    ("\xff\xfe", ""),
])
def test_hostile_files_get_clear_messages(tmp_path, body, words):
    path = tmp_path / "lab.toml"
    path.write_bytes(body.encode("latin-1") if body.startswith("\xff") else body.encode())
    lab, found = check_lab(path)
    assert lab is None and found
    assert all(p.message for p in found)
    assert words in " ".join(p.text("lab.toml") for p in found)


def test_lab_check_prints_one_line_per_problem_and_exits_2(tmp_path, capsys):
    good = write(tmp_path, GOOD)
    assert main(["lab", "check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "2 rigs on 3 hosts" in out and "2 replay slots (the replay service on 'lobby', ports 8083..8084)" in out
    assert main(["lab", "check", str(write(tmp_path, GOOD.replace("lobby_port = 8080", "lobby_port = 8080\nreplays = 0")))]) == 0
    assert "no replays" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text(_with('plant = "hil"', 'plant = "magic"').replace('name = "heli2"', 'name = "heli1"'))
    assert main(["lab", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and err[-1].endswith("2 problems in " + str(bad))
    with pytest.raises(LabFileError) as exc:
        load_lab(bad)
    assert len(exc.value.problems) == 2


@pytest.mark.parametrize("endpoint,ok", [
    ("tcp/10.0.0.1:7447", True),
    ("tls/heli.example.org:7447#listen_certificate_file=/etc/helilab/cert.pem;listen_private_key_file=/k.pem", True),
    ("tcp/[::1]:7447", True),
    ("tls/h:7447#x", False),
    ("tcp/10.0.0.1:7447#a=b c", False),
    ("tcp/10.0.0.1:0", False),
    ("tcp/999.0.0.1:7447", False),
    ("tcp/-bad-:7447", False),
    ("tcp/10.0.0.1:7447\n", False),
])
def test_endpoints_as_zenoh_writes_them(endpoint, ok):
    from backend.lab.schema import check_endpoint

    assert (check_endpoint(endpoint) is None) is ok, check_endpoint(endpoint)
