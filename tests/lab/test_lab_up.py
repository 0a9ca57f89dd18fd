"""``helilab lab up --rigs N``: a whole lab on one machine in one command, a session recorded on one rig
lands in the lab's index, and Ctrl-C stops it all, every backend at 0 V before the router goes."""

from __future__ import annotations

import json
import re
import signal
import time

import pytest
from argon2 import PasswordHasher

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.bus.keys import ALIVE_ANY, RigKeys
from backend.bus.session import open_session
from backend.bus.telemetry import unpack_telemetry
from tests.labproc import ask, reserve_port, reserve_ports, helilab, stop, wait_for

RIGS = ["rig1", "rig2"]          # two: this shared machine starts more backends only slowly


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    data = tmp_path_factory.mktemp("demo-lab")
    db = LabDB(data / "lab.db")          # a student who flies rig2 (a cheap hash: the test signs in quickly)
    db.add_user("ann", "student", "g1")
    db._db.execute("UPDATE users SET pw_hash = ? WHERE name = 'ann'",
                   (PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1).hash("ann's password"),))
    db.close()
    ep = f"tcp/127.0.0.1:{reserve_port()}"
    port = reserve_ports(len(RIGS) + 2)[0]          # the rigs' consoles, then the replay slots
    proc = helilab("lab", "up", "--rigs", str(len(RIGS)), "--data", str(data), "--listen", ep,
                   "--console-port", str(port), "--lobby-port", str(reserve_port()))
    try:
        wait_for(lambda: (data / "lab-access.json").exists() or proc.poll() is not None, 60, "the access file")
        assert proc.poll() is None, stop(proc)
        import socket

        wait_for(lambda: socket.socket().connect_ex(("127.0.0.1", int(ep.rsplit(":", 1)[1]))) == 0, 90,
                 "the lab router")
        yield {"proc": proc, "data": data, "ep": ep, "port": port}
    finally:
        if proc.poll() is None:
            stop(proc, timeout=30)


def test_a_demo_lab_flies_n_rigs_behind_one_access_controlled_router(lab):
    access = LabAccess.load(lab["data"] / "lab-access.json")
    assert access.rigs == tuple(RIGS)
    seen: dict[str, list] = {r: [] for r in RIGS}
    with open_session("client", connect=[lab["ep"]], auth=access.credentials("observer")) as s:
        subs = [s.declare_subscriber(RigKeys(r).telemetry, lambda x, r=r: seen[r].append(x)) for r in RIGS]
        try:
            wait_for(lambda: all(len(v) > 100 for v in seen.values()), 300, "telemetry of every rig")
        except TimeoutError:
            raise AssertionError(f"not every rig flies: {stop(lab['proc'])}") from None
        alive = {str(r.ok.key_expr) for r in s.liveliness().get(ALIVE_ANY, timeout=2.0) if r.ok is not None}
        for sub in subs:
            sub.undeclare()
    assert alive == {RigKeys(r).alive for r in RIGS}
    # the lab's rigs are named by the lab, each its own rig file in the data folder
    assert sorted(p.stem for p in (lab["data"] / "rigs").glob("*.toml")) == RIGS
    # an open client is refused by the lab's router
    import backend.bus.session as bs

    old, bs.CONNECT_TIMEOUT_S = bs.CONNECT_TIMEOUT_S, 2.0
    try:
        with pytest.raises(bs.SessionError):
            with open_session("client", connect=[lab["ep"]]):
                pass
    finally:
        bs.CONNECT_TIMEOUT_S = old


def test_each_rig_has_its_console_on_consecutive_ports(lab):
    from backend.launch.processes import serving

    for i, _ in enumerate(RIGS):
        wait_for(lambda i=i: serving(f"http://127.0.0.1:{lab['port'] + i}"), 90, f"console {i}")


def test_a_recorded_session_lands_in_the_lab_index(lab):
    access = LabAccess.load(lab["data"] / "lab-access.json")
    k = RigKeys("rig2")
    status: list[dict] = []
    with open_session("client", connect=[lab["ep"]], auth=access.credentials("console")) as s:
        sub = s.declare_subscriber(k.record_status, lambda x: status.append(json.loads(x.payload.to_bytes())))
        wait_for(lambda: status, 30, "rig2's recorder")
        # the recorder takes record/cmd under the lease only: ann signs in and takes rig2
        signin = ask(s, k.key("access/signin"), {"name": "ann", "password": "ann's password", "client": "t"})
        assert signin["ok"], signin
        ask(s, k.key("access/request"), {"token": signin["token"], "do": "browsers", "count": 1})  # her console
        got = ask(s, k.key("access/request"), {"token": signin["token"], "do": "join"})
        assert got["ok"] and got["lease"]["operator"] == "ann", got
        epoch = got["lease"]["epoch"]
        s.put(k.record_cmd, json.dumps({"start": True}).encode())             # no epoch: refused
        time.sleep(1.0)
        assert not status[-1]["recording"]
        anns = ask(s, k.key("access/request"), {"token": signin["token"], "do": "lease_key"})   # as her console
        assert anns["epoch"] == epoch, anns
        signed = {"epoch": epoch, "lease": anns["lease_key"]}
        s.put(k.record_cmd, json.dumps({"start": True, "epoch": epoch}).encode())       # no key: refused
        time.sleep(1.0)
        assert not status[-1]["recording"]
        s.put(k.record_cmd, json.dumps({"start": True, **signed}).encode())
        wait_for(lambda: status[-1]["recording"], 15, "recording")
        file = status[-1]["file"]
        time.sleep(2.0)
        s.put(k.record_cmd, json.dumps({"stop": True, **signed}).encode())
        wait_for(lambda: not status[-1]["recording"] and file in status[-1]["sessions"], 15, "stopped")
        sub.undeclare()
    db = LabDB(lab["data"] / "lab.db")
    try:
        wait_for(lambda: db.recordings({"role": "ta", "name": "t"}), 15, "the session in the index")
        (row,) = db.recordings({"role": "ta", "name": "t"})
        assert [r["file"] for r in db.recordings({"role": "student", "name": "ann"})] == [file]   # her lease's
        assert db.recordings({"role": "student", "name": "bob"}) == []
    finally:
        db.close()
    size = (lab["data"] / "recordings" / "rig2" / file).stat().st_size
    assert (row["rig"], row["file"], row["size"]) == ("rig2", file, size)
    assert 1.0 < row["duration_s"] < 10.0 and row["messages"] > 500


def test_ctrl_c_stops_every_rig_at_0_v_before_the_router(lab):
    access = LabAccess.load(lab["data"] / "lab-access.json")
    last: dict[str, dict] = {}
    volts: dict[str, tuple] = {}
    with open_session("client", connect=[lab["ep"]], auth=access.credentials("observer")) as s:
        subs = [s.declare_subscriber(RigKeys(r).status, lambda x, r=r: last.__setitem__(r, json.loads(x.payload.to_bytes())))
                for r in RIGS]
        subs += [s.declare_subscriber(RigKeys(r).telemetry,
                                      lambda x, r=r: volts.__setitem__(r, unpack_telemetry(x.payload.to_bytes()).u))
                 for r in RIGS]
        wait_for(lambda: len(last) == len(RIGS), 30, "every rig's status")
        lab["proc"].send_signal(signal.SIGINT)
        # the routers go last: every backend's final word reaches us through it
        wait_for(lambda: all(last[r].get("stopped") for r in RIGS), 30, "every backend saying it stopped")
        assert all(volts[r] == (0.0, 0.0) for r in RIGS), volts
    out = stop(lab["proc"], timeout=30)
    assert lab["proc"].returncode == 0, out
    assert "Traceback" not in out, out
    assert re.search(r"first start: account admin, password \S+", out)
    assert "rig rig1: console at http://127.0.0.1:" in out and "the lobby (every rig, sign in) at http://127.0.0.1:" in out
