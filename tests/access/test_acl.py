"""A bus only the lab can use: the router signs every process in and enforces each identity's rights.

Each case runs against a real ``helilab router --lab-config`` process; clients are ordinary
Zenoh client sessions signing in with an identity's credentials (or none, or wrong ones).
"""

from __future__ import annotations

import contextlib
import socket
import signal
import time

import pytest

from backend.access.acl import IDENTITIES, LabAccess
from backend.bus.keys import RigKeys
from backend.bus.session import SessionError, open_session
from tests.labproc import helilab, stop, wait_for
from tests.labproc import router as start_router

K = RigKeys("default")


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    path = tmp_path_factory.mktemp("lab") / "access.json"
    access = LabAccess.create(path, ["default"])
    router, endpoint = start_router("--lab-config", str(path))
    yield access, endpoint
    stop(router)


@contextlib.contextmanager
def signed_in(lab, identity: str):
    access, endpoint = lab
    with open_session("client", connect=[endpoint], auth=access.credentials(identity)) as s:
        yield s


def test_the_access_file_is_private_and_complete(lab):
    access, _ = lab
    assert access.path.stat().st_mode & 0o777 == 0o600
    assert access.dictionary_path.stat().st_mode & 0o777 == 0o600
    again = LabAccess.load(access.path)
    assert again.passwords == access.passwords and set(again.passwords) == set(IDENTITIES)
    assert len(set(access.passwords.values())) == len(IDENTITIES)     # one fresh secret each


@pytest.mark.parametrize("auth", [None, ("backend", "wrong password"), ("nobody", "x" * 20)])
def test_a_client_without_valid_credentials_is_refused_and_told_why(lab, auth, monkeypatch):
    """Refused, and the error names the fix: the lab file (no credentials given) or the right one
    (credentials the router does not know), never "is a router running there?"."""
    monkeypatch.setattr("backend.bus.session.CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(SessionError) as refused:
        with open_session("client", connect=[lab[1]], auth=auth):
            pass
    said = str(refused.value)
    assert "answered but refused" in said and "is a router running" not in said
    assert ("--lab-config FILE" in said) if auth is None else ("this identity's credentials" in said)


def test_no_router_at_all_is_said_as_such(monkeypatch):
    monkeypatch.setattr("backend.bus.session.CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as sock:                 # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(SessionError, match="is a router running there"):
        with open_session("client", connect=[f"tcp/127.0.0.1:{port}"]):
            pass


def _delivered(lab, sender: str, key: str, payload: bytes, receiver: str = "observer") -> bool:
    got: list[bytes] = []
    with signed_in(lab, receiver) as rx, signed_in(lab, sender) as tx:
        sub = rx.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
        time.sleep(0.4)
        for _ in range(5):
            tx.put(key, payload)
            time.sleep(0.05)
        deadline = time.monotonic() + 0.4          # a denied put is given the same time to arrive
        while payload not in got and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    return payload in got


@pytest.mark.parametrize("sender,key,allowed", [
    ("backend", K.telemetry, True),
    ("console", K.arm, True),
    ("console", K.telemetry, False),      # a console cannot spoof telemetry
    ("backend", K.telemetry_batch, True),
    ("console", K.telemetry_batch, False),   # nor its batches
    ("recorder", K.arm, False),           # the recorder cannot arm
    ("recorder", K.record_status, True),
    ("plant", K.io_encoders, True),
    ("plant", K.io_volts, False),         # only the backend drives the motors
    ("observer", K.kill, False),
    ("backend", RigKeys("other").telemetry, False),   # a rig the lab file does not list
    ("replay", RigKeys("replay-x").telemetry, True),
    ("replay", K.telemetry, False),       # a replay cannot pose as the live rig
    ("replay", RigKeys("replay-x").camera_image, True),     # it plays the recorded video back
    ("replay", K.camera_image, False),
    ("observer", K.telemetry, False),     # a foreign telemetry put
    ("recorder", K.telemetry, False),
    ("observer", K.status, False),
    ("access", K.access_lease, True),
    ("console", K.access_lease, False),   # only the lease authority says who holds the rig
    ("backend", K.access_lease, False),
    ("console", K.access_event, False),
    ("recorder", K.record_cmd, False),
    ("camera", K.camera_image, True),
    ("camera", K.camera_status, True),
    ("camera", K.telemetry, False),       # the camera draws telemetry, it cannot make it
    ("camera", K.arm, False),
    ("console", K.camera_image, False),   # only the camera shows the rig
])
def test_each_identity_may_put_only_its_keys(lab, sender, key, allowed):
    assert _delivered(lab, sender, key, f"{sender}->{key}".encode()) is allowed


@pytest.mark.parametrize("key", [K.access_event, K.access_lease])
def test_the_recorder_hears_the_lease_authority(lab, key):
    assert _delivered(lab, "access", key, b'{"from": "access"}', receiver="recorder")


@pytest.mark.parametrize("forger", ["plant", "console", "recorder", "observer", "access"])
def test_only_the_backend_may_hold_a_rigs_alive_token(lab, forger):
    """With no backend running, a token another identity declares for the rig is never seen."""
    with signed_in(lab, forger) as f, signed_in(lab, "console") as co, signed_in(lab, "observer") as ob:
        appeared: list[str] = []
        sub = ob.liveliness().declare_subscriber("helilab/*/alive", lambda s: appeared.append(str(s.key_expr)))
        token = f.liveliness().declare_token(K.alive)
        time.sleep(0.6)
        seen = [str(r.ok.key_expr) for r in co.liveliness().get("helilab/*/alive", timeout=1.0) if r.ok is not None]
        token.undeclare()
        sub.undeclare()
    assert seen == [] and appeared == []


def test_queries_reach_the_backend_only_from_identities_that_may_ask(lab):
    with signed_in(lab, "backend") as be:
        q = be.declare_queryable(K.config, lambda query: query.reply(query.key_expr, b"{}"))
        time.sleep(0.4)
        answers = {}
        for who in ("console", "recorder", "plant"):
            with signed_in(lab, who) as s:
                answers[who] = [r.ok is not None for r in s.get(K.config, timeout=1.0)]
        q.undeclare()
    assert answers["console"] == [True] and answers["recorder"] == [True]
    assert answers["plant"] == []


def test_a_replays_console_signs_in_at_a_lab_rigs_lease_authority_since_a_replay_rig_has_none(lab):
    """The lease authority answers access/signin on the lab's rigs only: a replay's console (the
    console identity) asks at a lab rig's key (``--sign-in-at``), where it is answered; nobody may
    answer at the replay rig's own key."""
    replay = RigKeys("replay-slot1")
    with signed_in(lab, "access") as au:
        qs = [au.declare_queryable(k.key("access/signin"), lambda query: query.reply(query.key_expr, b'{"ok": true}'))
              for k in (K, replay)]
        time.sleep(0.4)
        with signed_in(lab, "console") as co:
            at_lab = [r.ok is not None for r in co.get(K.key("access/signin"), timeout=1.0)]
            at_replay = [r.ok is not None for r in co.get(replay.key("access/signin"), timeout=1.0)]
        for q in qs:
            q.undeclare()
    assert at_lab == [True] and at_replay == []


def test_liveliness_tokens_obey_the_rules(lab):
    """Only the backend may say a rig is alive; the console sees its token, not a forged one."""
    with signed_in(lab, "backend") as be, signed_in(lab, "plant") as forger, signed_in(lab, "console") as co:
        real = be.liveliness().declare_token(K.alive)
        fake = forger.liveliness().declare_token(RigKeys("ghost").alive)
        time.sleep(0.5)
        seen = {str(r.ok.key_expr) for r in co.liveliness().get("helilab/*/alive", timeout=1.0) if r.ok is not None}
        real.undeclare()
        fake.undeclare()
    assert K.alive in seen
    assert RigKeys("ghost").alive not in seen


def test_a_whole_lab_flies_under_access_control(lab, tmp_path):
    """The backend signs in as itself; a console identity arms and commands; telemetry flows."""
    access, endpoint = lab
    backend = helilab("backend", "--connect", endpoint, "--lab-config", str(access.path))
    try:
        frames: list[bytes] = []
        with signed_in(lab, "console") as co:
            sub = co.declare_subscriber(K.telemetry, lambda s: frames.append(s.payload.to_bytes()))
            wait_for(lambda: len(frames) > 50, 90, "telemetry under access control")
            from backend.bus.telemetry import unpack_telemetry

            co.put(K.arm, b"{}")
            wait_for(lambda: unpack_telemetry(frames[-1]).armed, 5, "armed by the console identity")
            co.put(K.kill, b"{}")
            wait_for(lambda: not unpack_telemetry(frames[-1]).armed, 5, "killed")
            sub.undeclare()
    finally:
        out = stop(backend)
    assert "Traceback" not in out, out


def test_the_lab_config_command_makes_a_file_and_never_replaces_one_silently(tmp_path, capsys):
    from backend.cli import main

    path = tmp_path / "lab-access.json"
    assert main(["lab-config", str(path), "--rig", "default", "--rig", "rig2"]) == 0
    first = LabAccess.load(path)
    assert first.rigs == ("default", "rig2")
    assert main(["lab-config", str(path), "--rig", "default"]) == 2
    assert "exists" in capsys.readouterr().err and LabAccess.load(path).passwords == first.passwords
    assert main(["lab-config", str(path), "--rig", "default", "--force"]) == 0
    assert LabAccess.load(path).passwords != first.passwords
    assert main(["lab-config", str(tmp_path / "x.json"), "--rig", "Not A Rig"]) == 2


@pytest.mark.parametrize("sender,key,receiver", [
    ("backend", K.telemetry, "recorder"), ("backend", K.status, "observer"),
    ("access", K.access_event, "recorder"), ("access", K.access_lease, "recorder"),
    ("recorder", K.record_status, "console"),
])
def test_a_publisher_declared_first_reaches_a_subscriber_of_all_the_rigs_keys(lab, sender, key, receiver):
    """The recorder subscribes to ``helilab/<rig>/**`` after the backend's publishers exist: the router must
    tell those publishers of it, or nothing they put would ever be recorded."""
    got: list[bytes] = []
    with signed_in(lab, sender) as tx, signed_in(lab, receiver) as rx:
        pub = tx.declare_publisher(key)
        time.sleep(0.3)
        sub = rx.declare_subscriber(RigKeys("default").all, lambda s: got.append(s.payload.to_bytes()))
        time.sleep(0.5)
        for _ in range(5):
            pub.put(b"declared first")
            time.sleep(0.05)
        time.sleep(0.4)
        sub.undeclare()
        pub.undeclare()
    assert b"declared first" in got


def test_the_calibration_wizard_works_under_access_control(lab):
    """The wizard's backend answers the console only (it measures the telemetry its loop writes
    into shared memory, not the bus's)."""
    with signed_in(lab, "backend") as be:
        q = be.declare_queryable(K.calibration, lambda query: query.reply(query.key_expr, b"{}"))
        time.sleep(0.4)
        answers = {}
        for who in ("console", "recorder", "observer"):
            with signed_in(lab, who) as s:
                answers[who] = [r.ok is not None for r in s.get(K.calibration, timeout=1.0)]
        q.undeclare()
    assert answers == {"console": [True], "recorder": [], "observer": []}


@pytest.mark.parametrize("holder,seen", [("camera", True), ("plant", False), ("console", False)])
def test_only_the_camera_may_say_it_is_live(lab, holder, seen):
    """The console follows the camera's token; a token another identity declares never reaches it."""
    with signed_in(lab, holder) as h, signed_in(lab, "console") as co:
        token = h.liveliness().declare_token(K.camera_alive)
        time.sleep(0.5)
        got = {str(r.ok.key_expr) for r in co.liveliness().get("helilab/*/camera/alive", timeout=1.0)
               if r.ok is not None}
        token.undeclare()
    assert (K.camera_alive in got) is seen


def test_the_camera_and_the_lobby_hear_the_batched_telemetry_and_only_it(lab):
    for who in ("camera", "lobby"):
        assert _delivered(lab, "backend", K.telemetry_batch, b"ticks", receiver=who)
        assert not _delivered(lab, "backend", K.telemetry, b"tick", receiver=who)


def test_a_replay_and_its_own_console_work_under_access_control(lab, tmp_path):
    """``helilab replay --lab-config`` plays as ``replay-<file>`` and starts its console, which
    signs in to the router as the console (without credentials it could not connect at all); a
    console for one viewer that no browser opens stops after its idle limit, and the replay with it."""
    import threading

    from backend.bus.telemetry import pack_telemetry, unpack_telemetry
    from backend.recording.writer import McapRecorder
    from tests.labproc import free_port

    access, endpoint = lab
    path = tmp_path / "flight.mcap"
    rec = McapRecorder(path, "default", {"rig": "default"})
    for k in range(2500):                                    # five seconds resting on the table
        rec.put(K.telemetry, pack_telemetry(k * 0.002, k, 0, (0.0, -0.5, 0.0), (0.0,) * 6, (0.0,) * 6,
                                            (0.0, 0.0), "pd", "derivative", False), log_ns=10**9 + k * 2_000_000)
    rec.close()
    frames: list[bytes] = []
    with signed_in(lab, "console") as co:
        sub = co.declare_subscriber(RigKeys("replay-flight").telemetry, lambda s: frames.append(s.payload.to_bytes()))
        proc = helilab("replay", str(path), "--connect", endpoint, "--lab-config", str(access.path),
                       "--port", str(free_port()), "--speed", "1", "--play", "--sign-in-at", "default",
                       "--viewer", "ann", "--idle-exit", "5")
        out: list[str] = []
        reader = threading.Thread(target=lambda: out.extend(iter(proc.stdout.readline, "")), daemon=True)
        reader.start()
        try:
            wait_for(lambda: any("replay console at http://" in ln for ln in out), 60, "the replay's console")
            wait_for(lambda: len(frames) > 50, 20, "the replay's telemetry")
            assert unpack_telemetry(frames[-1]).y[1] == pytest.approx(-0.5)
            proc.wait(30)                        # nobody opened its console: it ends by itself
        finally:
            sub.undeclare()
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                proc.wait(20)
            reader.join(10)                      # this thread alone reads the pipe, to its end
    text = "".join(out)
    assert "did not start" not in text and "Traceback" not in text, text[-3000:]
    assert proc.returncode == 0 and "no browser has had the console open for 5 s" in text, text[-3000:]
    assert "the replay ends" in text


def test_only_the_lobby_asks_the_replay_service_and_only_the_service_answers(lab):
    """The lab's own keys (``helilab/lab/replay/...``): the replay service's identity alone may answer
    them, the lobby's alone may ask; the lobby asks the lease authority and the recorder's files as
    the service does, and puts a kill, but no other command."""
    from backend.bus.keys import LAB_SUFFIXES, lab_key

    asked: dict[str, list[bool]] = {}
    with signed_in(lab, "replays") as svc:
        qs = [svc.declare_queryable(lab_key(n), lambda query: query.reply(query.key_expr, b'{"ok": true}'))
              for n in LAB_SUFFIXES]
        time.sleep(0.4)
        for who in ("lobby", "console", "observer", "recorder", "access"):
            with signed_in(lab, who) as s:
                asked[who] = [r.ok is not None for n in LAB_SUFFIXES for r in s.get(lab_key(n), timeout=1.0)]
        for q in qs:
            q.undeclare()
    assert asked == {"lobby": [True] * len(LAB_SUFFIXES), "console": [], "observer": [], "recorder": [], "access": []}
    answered = {}
    with signed_in(lab, "lobby") as lobby:
        for impostor in ("console", "lobby", "access"):
            with signed_in(lab, impostor) as im:
                q = im.declare_queryable(lab_key("replay_start"), lambda query: query.reply(query.key_expr, b"{}"))
                time.sleep(0.4)
                answered[impostor] = [r.ok is not None for r in lobby.get(lab_key("replay_start"), timeout=1.0)]
                q.undeclare()
    assert answered == {"console": [], "lobby": [], "access": []}
    with signed_in(lab, "access") as au:
        q = au.declare_queryable(K.key("access/request"), lambda query: query.reply(query.key_expr, b"{}"))
        time.sleep(0.4)
        for who in ("lobby", "replays"):
            with signed_in(lab, who) as s:
                assert [r.ok is not None for r in s.get(K.key("access/request"), timeout=1.0)] == [True], who
        q.undeclare()
    assert _delivered(lab, "lobby", K.kill, b"{}") and not _delivered(lab, "lobby", K.arm, b"{}")
    assert not _delivered(lab, "replays", K.kill, b"{}")
