"""``helilab design`` and ``helilab sim`` as a user runs them."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from backend.cli import main


def test_design_json_has_the_documented_keys(capsys):
    assert main(["design", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("K1", "K2", "K3"):
        assert isinstance(out[key], float)
    assert np.array(out["lqr"]["K"]).shape == (2, 3) and np.array(out["lqr"]["P"]).shape == (2, 2)
    assert np.array(out["lqr_i"]["K"]).shape == (2, 5) and np.array(out["lqr_i"]["P"]).shape == (2, 2)
    assert np.array(out["observer"]["L"]).shape == (6, 3)
    assert len(out["observer"]["poles"]) == 6 and len(out["closed_loop"]["poles"]) == 5
    assert all(p[0] < 0 for p in out["closed_loop"]["poles"])
    differs = {r["entry"] for r in out["report_comparison"] if not r["match"]}
    assert "k3" in differs and "lqr_i.K[0,2]" not in differs


def test_design_text_says_where_the_report_differs(capsys):
    assert main(["design"]) == 0
    text = capsys.readouterr().out
    assert "DIFFERS" in text and "dropping the factor V_s*" in text


def test_bad_config_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[lqr]\nr = [0.0, 1.0]\n")
    assert main(["design", "--config", str(bad)]) == 2
    assert "lqr.r: R must be positive definite" in capsys.readouterr().err


@pytest.mark.parametrize("controller,observer,scenario", [
    ("pd", "none", "pitch_step"), ("lqr", "full", "elev_rate_step"),
    ("lqr_i", "elev_travel", "pitch_step"), ("feedforward", "none", "joystick_script")])
def test_sim_writes_csv_at_the_loop_rate_and_prints_metrics(tmp_path, controller, observer, scenario, bus_tier):
    out = tmp_path / "run.csv"
    res = subprocess.run([sys.executable, "-m", "backend.cli", "sim", "--controller", controller,
                          "--observer", observer, "--scenario", scenario, "--duration", "2",
                          "--out", str(out)], capture_output=True, text=True, check=True)
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 1000
    assert float(rows[1]["t"]) - float(rows[0]["t"]) == pytest.approx(0.002)
    assert all(abs(float(r["Vf"])) <= 5.0 for r in rows)
    assert "real time" in res.stdout
    if scenario != "joystick_script":
        assert "overshoot" in res.stdout


def test_sim_rejects_a_scenario_the_controller_cannot_fly(bus_tier):
    res = subprocess.run([sys.executable, "-m", "backend.cli", "sim", "--controller", "lqr",
                          "--scenario", "travel_rate_step"], capture_output=True, text=True)
    assert res.returncode != 0 and "travel_rate_step" in res.stderr


@pytest.mark.parametrize("argv,text", [
    (["export", "missing.mcap", "--format", "csv"], "missing.mcap"),
    (["replay", "README.md", "--speed", "1"], "not an MCAP recording"),
    (["recording", "repair", "pyproject.toml"], "not an MCAP recording"),
    (["design", "--rig", "nosuchrig"], "rig file not found"),
])
def test_bad_files_are_clear_errors(capsys, argv, text):
    assert main(argv) == 2
    assert text in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["backend", "--listen", "tcp/127.0.0.1:17999"],
    ["record", "--listen", "tcp/127.0.0.1:17999"],
])
def test_listen_on_a_client_is_a_clear_error(argv, bus_tier):
    res = subprocess.run([sys.executable, "-m", "backend.cli", *argv], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "cannot listen" in res.stderr and ("--mode peer" in res.stderr or "helilab router" in res.stderr)


def test_no_router_is_a_clear_error_naming_the_endpoint(bus_tier):
    from tests.labproc import reserve_port

    endpoint = f"tcp/127.0.0.1:{reserve_port()}"
    res = subprocess.run([sys.executable, "-m", "backend.cli", "record", "--connect", endpoint],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert endpoint in res.stderr and "helilab router" in res.stderr
    assert "Traceback" not in res.stderr


def test_up_says_when_the_lab_is_ready_and_stops_everything_on_ctrl_c(bus_tier):
    import signal

    from tests.labproc import Output, reserve_port, helilab

    port = reserve_port()
    up = helilab("up", "--port", str(port), "--listen", f"tcp/127.0.0.1:{reserve_port()}",
                 "--foxglove-port", str(reserve_port()))
    out = Output(up)
    lines = out.lines
    try:
        out.until(lambda ls: any("the lab is ready" in ln for ln in ls), 90, "the lab is ready")
        assert any(f"open http://127.0.0.1:{port}" in ln for ln in lines), "".join(lines)
        ready = next(ln for ln in lines if "the lab is ready" in ln)      # the first flight as the README has it
        assert ready.index("Join queue") < ready.index("Arm") < ready.index("Take off") < ready.index("stick")
        assert "starting the lab" in lines[0]
    finally:
        up.send_signal(signal.SIGINT)
        rest = up.communicate(timeout=40)[0]
    assert up.returncode == 0 and "Traceback" not in "".join(lines) + rest


def test_the_parts_of_up_stop_when_up_itself_is_killed(bus_tier):
    """SIGKILL gives helilab up no chance to stop its parts: they notice and stop themselves."""
    import signal
    import socket
    import time

    from tests.labproc import Output, reserve_port, helilab, wait_for

    port, router_port = reserve_port(), reserve_port()
    up = helilab("up", "--port", str(port), "--listen", f"tcp/127.0.0.1:{router_port}",
                 "--foxglove-port", str(reserve_port()))
    try:
        Output(up).until(lambda ls: any("the lab is ready" in ln for ln in ls), 90, "the lab is ready")
        up.send_signal(signal.SIGKILL)
        up.wait(10)

        def listening(p: int) -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", p)) == 0

        wait_for(lambda: not listening(port) and not listening(router_port), 30,
                 "the console and the router to stop after their parent was killed")
    finally:
        if up.poll() is None:
            up.kill()


@pytest.mark.parametrize("name,lab_config,ok", [
    (None, "lab-access.json", True),            # the default name: replay-<file>
    ("replay-flight-3", "lab-access.json", True),
    ("default", "lab-access.json", False),      # a live rig's name
    ("replay", "lab-access.json", False),       # the prefix is "replay-"
    ("default", None, True),                    # an open bus has no ACL to refuse it
])
def test_a_replays_name_under_access_control_keeps_the_replay_prefix(name, lab_config, ok):
    from backend.cli.rec import ReplayArgError, check_replay_name

    if ok:
        check_replay_name(name, lab_config)
    else:
        with pytest.raises(ReplayArgError, match="replay-"):
            check_replay_name(name, lab_config)


@pytest.mark.parametrize("extra,ok,words", [
    (["--sign-in-at", "rig1", "--viewer", "sam", "--idle-exit", "120"], True, ""),
    (["--viewer", "sam"], False, "--viewer needs --sign-in-at"),
    (["--no-ui", "--sign-in-at", "rig1"], False, "not with --no-ui"),
    (["--sign-in-at", "../rig1"], None, ""),            # refused by the parser, as the lab's rig names
    (["--sign-in-at", "rig1", "--viewer", "sam sue"], None, ""),
    (["--idle-exit", "1"], None, ""),
    (["--idle-exit", "nan"], None, ""),
])
def test_a_replays_console_options_are_checked(extra, ok, words):
    """Who signs the replay console's browsers in, who may watch, and when it stops: its own options."""
    from backend.cli.main import build_parser
    from backend.cli.rec import ReplayArgError, check_console_args, console_argv

    parser = build_parser()
    if ok is None:
        with pytest.raises(SystemExit):
            parser.parse_args(["replay", "f.mcap", *extra])
        return
    args = parser.parse_args(["replay", "f.mcap", *extra])
    if ok:
        check_console_args(args)
        argv = console_argv("replay-slot1", args)
        assert argv[argv.index("--sign-in-at") + 1] == "rig1" and argv[argv.index("--viewer") + 1] == "sam"
        assert argv[argv.index("--idle-exit") + 1] == "120" and "--replay" in argv
    else:
        with pytest.raises(ReplayArgError, match=words):
            check_console_args(args)


@pytest.mark.parametrize("extra,play", [([], False), (["--paused"], False), (["--play"], True),
                                        (["--play", "--paused"], None)])
def test_a_replay_waits_at_0_for_play_unless_told_to_play(extra, play):
    """``helilab replay FILE`` starts paused (a viewer's Play starts it); ``--play`` plays at once;
    ``--paused`` says the default; both at once is an error."""
    from backend.cli.main import build_parser

    parser = build_parser()
    if play is None:
        with pytest.raises(SystemExit):
            parser.parse_args(["replay", "f.mcap", *extra])
        return
    assert parser.parse_args(["replay", "f.mcap", *extra]).play is play


@pytest.mark.parametrize("extra,host,warned", [
    ([], "127.0.0.1", False),
    (["--host", "0.0.0.0"], "127.0.0.1", True),              # no sign-in: loopback only, and said so
    (["--host", "10.1.2.3"], "127.0.0.1", True),
    (["--host", "::1"], "::1", False),                        # a loopback address is kept
    (["--host", "localhost"], "localhost", False),
    (["--host", "0.0.0.0", "--sign-in-at", "rig1"], "0.0.0.0", False),   # signed in: shared as asked
])
def test_a_replay_console_without_sign_in_binds_loopback_only_and_says_so(extra, host, warned, caplog):
    from backend.cli.main import build_parser
    from backend.cli.rec import console_argv, console_host

    args = build_parser().parse_args(["replay", "f.mcap", *extra])
    with caplog.at_level("INFO", logger="backend.cli"):
        got = console_host(args)
    assert got == host
    said = [r for r in caplog.records if "open to anyone who reaches it" in r.getMessage()]
    if "--sign-in-at" in extra:
        assert not said
    else:
        assert len(said) == 1 and f"bound to {host} only; use --sign-in-at to share it" in said[0].getMessage()
        assert (said[0].levelname == "WARNING") is warned
    args.host = got
    argv = console_argv("replay-x", args)
    assert argv[argv.index("--host") + 1] == host


@pytest.mark.parametrize("host,signed_in,bound", [
    ("0.0.0.0", False, "127.0.0.1"), ("::", False, "127.0.0.1"), ("192.168.1.20", False, "127.0.0.1"),
    ("lab.example.org", False, "127.0.0.1"), ("127.0.0.2", False, "127.0.0.2"), ("::1", False, "::1"),
    ("0.0.0.0", True, "0.0.0.0"), ("lab.example.org", True, "lab.example.org"),
])
def test_the_replay_consoles_own_host_rule(host, signed_in, bound):
    """The rule the console (``python -m app --replay``) applies as well as ``helilab replay``."""
    from backend.launch.options import replay_console_host

    assert replay_console_host(host, signed_in) == bound


@pytest.mark.parametrize("extra", [["--idle-exit", "1"], ["--idle-exit", "nan"], ["--sign-in-at", "../rig1"],
                                   ["--sign-in", "--viewer", "sam sue"], ["--sign-in", "--viewer", ""]])
def test_the_consoles_own_replay_options_are_checked_as_helilab_replays_are(extra, capsys):
    """``helilab ui`` (``python -m app``) takes the same checks for the options ``helilab replay`` passes it."""
    from app.console.__main__ import main as ui_main

    with pytest.raises(SystemExit) as exc:
        ui_main(extra)
    assert exc.value.code == 2 and "error" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["up", "access --rig default"])
@pytest.mark.parametrize("flag, value, name", [("--slot", "-1", "slot_s"), ("--idle", "nan", "idle_s"),
                                               ("--grace", "inf", "grace_s"), ("--claim", "0", "claim_s"),
                                               ("--claim", "1e9", "claim_s")])
def test_a_lease_setting_out_of_range_is_a_clear_error_before_anything_starts(capsys, tmp_path, command, flag,
                                                                              value, name):
    argv = [*command.split(), "--lab-db" if command != "up" else "--data",
            str(tmp_path / ("lab.db" if command != "up" else "data")), flag, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"lease policy {name} must be within" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())              # refused before a data folder or database was made


def test_helilab_up_remakes_an_older_access_file_without_the_new_identities(tmp_path):
    """An access file of an older helilab (without identities added since, such as the lobby's)
    is made anew by ``helilab up``, whose parts all read it from the same folder: the lab starts
    instead of refusing; the file's rigs are kept."""
    import json

    from backend.access.acl import IDENTITIES, LabAccess, StaleAccessFile
    from backend.cli.net import prepare_access

    path, _ = prepare_access(tmp_path, "default")
    old = json.loads(path.read_text())
    old["rigs"].append("second")
    del old["passwords"]["lobby"]
    path.write_text(json.dumps(old))
    with pytest.raises(StaleAccessFile):
        LabAccess.load(path)
    again, password = prepare_access(tmp_path, "default")
    lab = LabAccess.load(again)
    assert password is None                                    # the admin made on the first start stays
    assert set(IDENTITIES) <= set(lab.passwords) and set(lab.rigs) == {"default", "second"}
    assert lab.passwords["console"] != old["passwords"]["console"]     # fresh credentials for every part
