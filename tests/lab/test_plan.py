"""What each host runs for a lab file (``lab node``): parts by host, stages, rig files named by the lab."""

from __future__ import annotations

import pytest

from backend.cli.main import build_parser, main
from backend.lab.config import load_lab
from backend.lab.plan import (BACKEND, CONSOLE, ROUTER, SERVICE, console_urls, host_parts, lobby_argv, replay_slots,
                              replay_urls)
from plant.params import load_rig
from tests.lab.test_lab_file import GOOD


@pytest.fixture
def lab(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text(GOOD.replace('plant = "hil"', 'plant = "hil"\nhil_emulator = true'))
    return load_lab(p)


def names(parts):
    return [p.name for p in parts]


def test_a_rig_pc_runs_its_router_its_rigs_and_their_guard(lab):
    parts = host_parts(lab, "pc1", lab.path)
    assert names(parts) == ["router pc1", "backend heli1", "recorder heli1", "link guard pc1"]
    assert [p.stage for p in parts] == [ROUTER, BACKEND, SERVICE, SERVICE]
    backend = parts[1].argv
    assert backend[:2] == ("backend", "--rig") and load_rig(backend[2]).name == "heli1"
    assert ("--plant", "hil") == backend[backend.index("--plant"):backend.index("--plant") + 2]
    assert "--hil-emulator" in backend and "--leases" in backend
    assert "--leases" in parts[2].argv                     # the recorder follows the lease too
    assert backend[backend.index("--connect") + 1] == "tcp/10.0.0.11:7447"      # its own host's router
    assert backend[backend.index("--lab-config") + 1] == str(lab.access)


def test_the_lab_router_host_runs_the_authority_for_every_rig_the_index_and_one_console_a_rig(lab):
    parts = host_parts(lab, "lobby", lab.path)
    assert names(parts) == ["router lobby", "lease authority", "session index", "replay service", "console heli1",
                            "console heli2", "lobby"]
    access = parts[1].argv
    rigs = [load_rig(access[i + 1]).name for i, a in enumerate(access) if a == "--rig"]
    assert rigs == ["heli1", "heli2"]
    consoles = [p for p in parts if p.stage == CONSOLE and p.rig]
    assert [p.url for p in consoles] == [f"http://127.0.0.1:{lab.console_port + i}" for i in range(2)]
    assert all("--sign-in" in p.argv for p in consoles)          # the lab's consoles sign their browsers in
    (lobby,) = [p for p in parts if p.name == "lobby"]
    assert lobby.url == f"http://127.0.0.1:{lab.lobby_port}" and lobby.argv[:3] == ("lobby", "--lab", str(lab.path))
    assert "--replay-dir" not in lobby.argv and "--replay-slot" not in lobby.argv     # the lobby starts no replay
    (replays,) = [p for p in parts if p.name == "replay service"]
    assert replays.stage == SERVICE and replays.argv[:3] == ("replays", "--lab", str(lab.path))
    assert replays.argv[replays.argv.index("--replay-dir") + 1] == str(lab.data / "replays")   # the lab's data folder
    assert all(not p.argv[0] == "backend" for p in parts)


def test_the_lease_authority_runs_with_the_lab_files_lease_settings(tmp_path):
    from backend.cli.main import build_parser
    from tests.lab.test_lab_file import GOOD

    p = tmp_path / "lab.toml"
    p.write_text(GOOD.replace('data = "data"', 'data = "data"\nslot_min = 45\nidle_s = 90.5\ngrace_s = 25\n'
                                               'claim_s = 120'))
    lab = load_lab(p)
    (authority,) = [q for q in host_parts(lab, "lobby", lab.path) if q.name == "lease authority"]
    args = build_parser().parse_args(list(authority.argv))       # as helilab access reads its command line
    assert (args.slot, args.idle, args.grace, args.claim) == (45.0, 90.5, 25.0, 120.0)


def test_a_demo_lab_file_carries_lab_ups_settings(tmp_path):
    from backend.lab.plan import demo_lab_file

    lab = load_lab(demo_lab_file(2, tmp_path, "tcp/127.0.0.1:7447", settings={"slot_min": 5.0, "claim_s": 30.0}))
    assert (lab.slot_min, lab.idle_s, lab.grace_s, lab.claim_s) == (5.0, 180.0, 10.0, 30.0)
    with pytest.raises(ValueError):
        demo_lab_file(2, tmp_path, "tcp/127.0.0.1:7447", settings={"rigs": 3})


def test_lab_up_refuses_a_demo_labs_settings_beside_a_lab_file(lab, capsys):
    assert main(["lab", "up", "--lab", str(lab.path), "--slot", "5"]) == 2
    assert "--slot" in capsys.readouterr().err and not lab.access.exists()      # nothing started


def test_with_a_proxy_the_lobby_host_runs_caddy_and_every_page_is_opened_at_the_labs_one_address(tmp_path):
    from backend.lab.plan import console_urls, lobby_argv

    p = tmp_path / "lab.toml"
    p.write_text(GOOD.replace('data = "data"', 'data = "data"\nproxy_port = 8443'))
    lab = load_lab(p)
    parts = host_parts(lab, "lobby", lab.path)
    (proxy,) = [q for q in parts if q.name == "proxy"]
    assert proxy.stage == CONSOLE and proxy.argv == ("lab", "proxy", "--lab", str(lab.path), "--console-host",
                                                      "127.0.0.1")
    consoles = [q for q in parts if q.rig and q.stage == CONSOLE]
    assert [q.public for q in consoles] == ["http://10.0.0.1:8443/rig/heli1/", "http://10.0.0.1:8443/rig/heli2/"]
    assert [q.url for q in consoles] == ["http://127.0.0.1:8081", "http://127.0.0.1:8082"]   # checked directly
    for q in consoles:
        assert q.argv[q.argv.index("--public-origin") + 1] == "http://10.0.0.1:8443"
    (lobby,) = [q for q in parts if q.name == "lobby"]
    assert lobby.public == "http://10.0.0.1:8443/"
    argv = lobby_argv(lab, console_urls(lab), "127.0.0.1")          # what helilab lobby --lab runs
    assert argv[argv.index("--public-origin") + 1] == "http://10.0.0.1:8443"
    assert [argv[i + 1] for i, a in enumerate(argv) if a == "--rig"] == [
        "heli1=http://10.0.0.1:8443/rig/heli1/", "heli2=http://10.0.0.1:8443/rig/heli2/"]
    assert all(q.name != "proxy" for q in host_parts(lab, "pc1", lab.path))        # the lab router's host only


def test_without_a_proxy_nothing_is_proxied(lab):
    from backend.lab.plan import console_urls, lobby_argv

    parts = host_parts(lab, "lobby", lab.path)
    assert all(q.name != "proxy" and not q.public and "--public-origin" not in q.argv for q in parts)
    assert "--public-origin" not in lobby_argv(lab, console_urls(lab), "127.0.0.1")


def test_a_proxied_lab_without_caddy_says_so_before_anything_starts(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    data = tmp_path / "demo"
    assert main(["lab", "up", "--rigs", "1", "--data", str(data), "--proxy-port", "8443"]) == 2
    err = capsys.readouterr().err
    assert "no caddy command" in err and "apt-get install caddy" in err, err
    assert not (data / "lab-access.json").exists() and not (data / "lab.db").exists()


def test_the_replay_service_gets_its_slots_from_one_table_of_their_addresses_and_the_lobby_none(lab):
    assert replay_urls(lab, "10.0.0.1") == ["http://10.0.0.1:8083", "http://10.0.0.1:8084"]
    assert replay_slots(lab) == [(8083, "http://127.0.0.1:8083"), (8084, "http://127.0.0.1:8084")]
    argv = lobby_argv(lab, console_urls(lab), "127.0.0.1")
    assert not any(a.startswith("--replay") for a in argv)
    (replays,) = [p for p in host_parts(lab, "lobby", lab.path, "10.0.0.1") if p.name == "replay service"]
    args = build_parser().parse_args(list(replays.argv))         # as helilab replays reads its command line
    assert (args.lab, args.host, args.replay_dir) == (str(lab.path), "10.0.0.1", str(lab.data / "replays"))
    assert all(p.name != "replay service" for p in host_parts(lab, "pc1", lab.path))   # the lobby's host only


def test_a_lab_without_replays_runs_no_replay_service(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text(GOOD.replace('lobby_port = 8080', 'lobby_port = 8080\nreplays = 0'))
    lab = load_lab(p)
    assert replay_urls(lab) == [] and replay_slots(lab) == []
    assert all(q.name != "replay service" for q in host_parts(lab, "lobby", lab.path))
    assert main(["replays", "--lab", str(p)]) == 2           # nothing to serve: said, nothing started


def test_an_unknown_host_is_refused(lab):
    with pytest.raises(KeyError):
        host_parts(lab, "pc9", lab.path)


@pytest.mark.parametrize("argv", [["lab", "up", "--rigs", "0"], ["lab", "up", "--rigs", "65"],
                                  ["lab", "up", "--rigs", "x"], ["lab", "up", "--rigs", "2", "--lab", "f"],
                                  ["lab", "node", "--lab", "f"]])
def test_bad_command_lines_are_refused_with_exit_code_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and "error" in capsys.readouterr().err


def test_a_rig_pc_without_the_labs_access_file_says_where_to_get_it(lab, capsys):
    assert not lab.access.exists()
    assert main(["lab", "node", "--lab", str(lab.path), "--host", "pc1"]) == 2
    err = capsys.readouterr().err
    assert "copy it from the lab router's host (lobby)" in err and not lab.access.exists()


def test_an_access_file_for_other_rigs_is_refused_with_the_command_that_remakes_it(lab, capsys):
    from backend.access.acl import LabAccess

    LabAccess.create(lab.access, ["heli1"])
    assert main(["lab", "node", "--lab", str(lab.path), "--host", "pc1"]) == 2
    assert "--force --rig heli1 --rig heli2" in capsys.readouterr().err


def test_with_a_proxy_the_replay_slots_are_opened_at_the_labs_one_address(tmp_path):
    from backend.replays.pool import ReplaySettings, Slot, replay_argv

    p = tmp_path / "lab.toml"
    p.write_text(GOOD.replace('data = "data"', 'data = "data"\nproxy_port = 8443'))
    lab = load_lab(p)
    assert replay_urls(lab) == ["http://10.0.0.1:8443/replay/1/", "http://10.0.0.1:8443/replay/2/"]
    slots = replay_slots(lab)
    assert slots == [(8083, "http://10.0.0.1:8443/replay/1/"), (8084, "http://10.0.0.1:8443/replay/2/")]  # bound, shown
    # the service passes the public origin on: the replay's console accepts pages that came through Caddy
    replay = replay_argv(Slot(1, *slots[0]), tmp_path / "f.mcap", "ann", "heli1",
                         ReplaySettings((), None, public_origins=("http://10.0.0.1:8443",)))
    assert replay[replay.index("--public-origin") + 1] == "http://10.0.0.1:8443"
    args = build_parser().parse_args(replay[replay.index("replay"):])
    from backend.cli.rec import console_argv

    ui = console_argv("replay-slot1", args)
    assert ui[ui.index("--public-origin") + 1] == "http://10.0.0.1:8443" and ui[ui.index("--port") + 1] == "8083"
