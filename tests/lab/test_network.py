"""Rigs on different machines: three hosts on three loopback addresses, their routers linked with the
lab's sign-in and access control, one link through a proxy the test cuts and restores mid-flight:
the lobby loses the rig within 2 s, the rig holds hover on its deadman, lands once the lease
authority has been silent for the grace period, and the lobby gets it back.

Hosts: ``lobby`` (127.0.0.2: the lab router, the lease authority, the index, the consoles),
``pc1`` (127.0.0.3: rig1, its link to the lobby through the proxy) and ``pc2`` (127.0.0.4:
rig2, linked directly). Each runs ``helilab lab node --lab FILE --host NAME``.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque

import pytest
from argon2 import PasswordHasher

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.bus.keys import ALIVE_ANY, RigKeys
from backend.bus.session import SessionError, open_session
from backend.bus.telemetry import unpack_telemetry
from backend.control.faults import F_DEADMAN
from tests.lab.proxy import LinkProxy
from tests.labproc import ask, reserve_port, helilab, stop, wait_for

V_MAX = 5.0
GRACE_S = 3.0          # the lab file's link_grace_s: a silent lease authority lands the rig
ADDR = {"lobby": "127.0.0.2", "pc1": "127.0.0.3", "pc2": "127.0.0.4"}


def lab_text(ports: dict[str, int], proxy_port: int, console_port: int) -> str:
    hosts = "".join(f'[[hosts]]\nname = "{h}"\naddress = "{a}"\n\n' for h, a in ADDR.items())
    routers = "".join(f'[[routers]]\nhost = "{h}"\nlisten = ["tcp/{ADDR[h]}:{ports[h]}"]\n\n' for h in ADDR)
    return (f'[lab]\nname = "netlab"\nlobby = "lobby"\nconsole_port = {console_port}\ndata = "data"\n'
            f'link_lease_s = 1.0\nlink_grace_s = {GRACE_S}\n\n{hosts}{routers}'
            f'[[links]]\nfrom = "pc1"\nto = "lobby"\nendpoint = "tcp/127.0.0.1:{proxy_port}"\n\n'
            f'[[links]]\nfrom = "pc2"\nto = "lobby"\n\n'
            '[[rigs]]\nname = "rig1"\nhost = "pc1"\n\n[[rigs]]\nname = "rig2"\nhost = "pc2"\n')


class Watch:
    """A signed-in client's view of rigs: telemetry, status, liveliness changes, with arrival times."""

    def __init__(self, session, rigs: list[str]) -> None:
        self.tel = {r: deque(maxlen=30000) for r in rigs}
        self.status = {r: deque(maxlen=2000) for r in rigs}
        self.alive: list[tuple[float, str, str]] = []
        self.subs = []
        for r in rigs:
            k = RigKeys(r)
            self.subs.append(session.declare_subscriber(k.telemetry, lambda s, r=r: self.tel[r].append(
                (time.monotonic(), unpack_telemetry(s.payload.to_bytes())))))
            self.subs.append(session.declare_subscriber(k.status, lambda s, r=r: self.status[r].append(
                (time.monotonic(), json.loads(s.payload.to_bytes())))))
        self.subs.append(session.liveliness().declare_subscriber(ALIVE_ANY, lambda s: self.alive.append(
            (time.monotonic(), str(s.key_expr), str(s.kind)))))

    def ticks(self, rig: str, since: float = 0.0) -> list:
        """Telemetry of ``rig`` that arrived after ``since`` (a snapshot: the deque keeps filling)."""
        return [tm for t, tm in list(self.tel[rig]) if t > since]

    def fresh(self, rig: str, within: float = 0.5) -> bool:
        return bool(self.tel[rig]) and time.monotonic() - self.tel[rig][-1][0] < within

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


@pytest.fixture(scope="module")
def net(tmp_path_factory, bus_tier):
    d = tmp_path_factory.mktemp("netlab")
    ports = {h: reserve_port() for h in ADDR}
    proxy_port = reserve_port()
    path = d / "lab.toml"
    path.write_text(lab_text(ports, proxy_port, reserve_port()))
    (d / "data").mkdir()
    db = LabDB(d / "data" / "lab.db")
    cheap = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)
    db.add_user("ann", "student", "g1")
    db._db.execute("UPDATE users SET pw_hash = ? WHERE name = 'ann'", (cheap.hash("ann's password"),))
    db.close()
    proxy = LinkProxy(("127.0.0.1", proxy_port), (ADDR["lobby"], ports["lobby"]))
    lobby = helilab("lab", "node", "--lab", str(path), "--host", "lobby")
    procs = [lobby]
    try:
        wait_for(lambda: (d / "data" / "lab-access.json").exists(), 30, "the lobby's access file")
        procs += [helilab("lab", "node", "--lab", str(path), "--host", h) for h in ("pc1", "pc2")]
        access = LabAccess.load(d / "data" / "lab-access.json")
        eps = {h: f"tcp/{ADDR[h]}:{p}" for h, p in ports.items()}
        yield {"access": access, "eps": eps, "proxy": proxy, "procs": procs, "dir": d}
    finally:
        outs = [stop(p, timeout=20) for p in reversed(procs)]
        proxy.close()
        for out in outs:
            assert "Traceback" not in out, out


def test_every_host_binds_its_own_loopback_address(net):
    import socket

    for host, ep in net["eps"].items():
        h, p = ep.split("/")[1].rsplit(":", 1)
        wait_for(lambda: socket.socket().connect_ex((h, int(p))) == 0, 30, f"{host}'s router on {ep}")


def test_the_network_refuses_a_router_or_client_without_the_lab_credentials(net, monkeypatch):
    monkeypatch.setattr("backend.bus.session.CONNECT_TIMEOUT_S", 2.0)
    for ep in net["eps"].values():
        with pytest.raises(SessionError):
            with open_session("client", connect=[ep], auth=("router", "not the password")):
                pass
    # a router that signs in wrongly links to nothing: nothing it publishes reaches the lobby
    got = []
    with open_session("client", connect=[net["eps"]["lobby"]], auth=net["access"].credentials("console")) as co, \
            open_session("router", ["tcp/127.0.0.1:0"], [net["eps"]["lobby"]],
                         settings={"transport/auth/usrpwd": {"user": "router", "password": "guess"}}) as rogue:
        sub = co.declare_subscriber(RigKeys("rig1").telemetry, lambda s: got.append(s))
        time.sleep(1.0)
        for _ in range(10):
            rogue.put(RigKeys("rig1").telemetry, b"forged")
            time.sleep(0.05)
        time.sleep(0.5)
        sub.undeclare()
    assert not any(s.payload.to_bytes() == b"forged" for s in got)


def test_a_cut_link_costs_the_remote_console_the_rig_never_its_safety(net):
    access, eps, proxy = net["access"], net["eps"], net["proxy"]
    k1 = RigKeys("rig1")
    with open_session("client", connect=[eps["lobby"]], auth=access.credentials("console")) as console, \
            open_session("client", connect=[eps["pc1"]], auth=access.credentials("observer")) as rigside:
        far, near = Watch(console, ["rig1", "rig2"]), Watch(rigside, ["rig1"])
        wait_for(lambda: far.fresh("rig1") and far.fresh("rig2"), 90, "both rigs' telemetry at the lobby")
        wait_for(lambda: near.fresh("rig1"), 10, "rig1's telemetry on its own router")

        # the lease, over the network, from the authority on the lobby
        signin = ask(console, k1.key("access/signin"), {"name": "ann", "password": "ann's password", "client": "t"})
        assert signin["ok"], signin
        ask(console, k1.key("access/request"), {"token": signin["token"], "do": "browsers", "count": 1})  # her console
        got = ask(console, k1.key("access/request"), {"token": signin["token"], "do": "join"})
        assert got["ok"] and got["lease"]["operator"] == "ann", got
        epoch = got["lease"]["epoch"]
        key = ask(console, k1.key("access/request"), {"token": signin["token"], "do": "lease_key"})
        assert key["epoch"] == epoch, key
        signed = {"epoch": epoch, "lease": key["lease_key"]}     # her console's, from the authority

        stick = {"x": 0.0, "y": -0.8, "held": True, "client": "far-console", **signed}
        flying = threading.Event()
        done = threading.Event()

        def operator() -> None:                 # the remote operator keeps flying whatever happens
            while not done.is_set():
                try:
                    console.put(k1.joystick, json.dumps(stick).encode())
                except Exception:
                    pass
                time.sleep(0.02)

        threading.Thread(target=operator, daemon=True).start()
        console.put(k1.arm, json.dumps(signed).encode())
        wait_for(lambda: near.tel["rig1"][-1][1].armed, 10, "rig1 armed from the lobby")
        e0 = near.tel["rig1"][-1][1].y[1]
        wait_for(lambda: near.tel["rig1"][-1][1].y[1] > e0 + 0.05, 20, "rig1 climbing on the remote stick")
        flying.set()

        t_cut = time.monotonic()
        proxy.cut()
        wait_for(lambda: any(t > t_cut and key == k1.alive and "DELETE" in kind for t, key, kind in far.alive),
                 5, "the lobby losing rig1's liveliness")
        lost = min(t for t, key, kind in far.alive if t > t_cut and key == k1.alive) - t_cut
        assert lost < 2.0, f"the lobby took {lost:.2f} s to lose rig1"
        time.sleep(0.3)
        assert not far.fresh("rig1", 0.3), "telemetry of rig1 still arrives at the lobby over a cut link"
        assert far.fresh("rig2"), "rig2's link was cut too"

        # rig side: the stick stopped arriving, so the deadman holds hover; volts within limits
        wait_for(lambda: near.tel["rig1"][-1][1].flags & F_DEADMAN, 3, "rig1's deadman")
        t_dead = next(t for t, tm in list(near.tel["rig1"]) if t > t_cut and tm.flags & F_DEADMAN)
        assert t_dead - t_cut < 1.5, f"deadman after {t_dead - t_cut:.2f} s"
        time.sleep(1.0)
        after = near.ticks("rig1", t_dead)
        assert after and all(tm.armed for tm in after)
        assert all(abs(v) <= V_MAX + 1e-6 for tm in near.ticks("rig1") for v in tm.u)
        assert all(tm.r[0] == 0.0 and tm.r[1] == 0.0 for tm in after[10:]), "hover is p_c = 0, ė_c = 0"
        assert any(st.get("deadman") for t, st in near.status["rig1"] if t > t_cut)

        # the link stays down past the grace period: the rig PC's guard lands the leased rig
        wait_for(lambda: any(st.get("manoeuvre") == "land" for t, st in list(near.status["rig1"]) if t > t_cut),
                 GRACE_S + 5, "rig1 landing")
        t_land = next(t for t, st in list(near.status["rig1"]) if t > t_cut and st.get("manoeuvre") == "land")
        assert t_land - t_cut > GRACE_S - 0.5, "landed before the grace period"
        wait_for(lambda: not near.tel["rig1"][-1][1].armed, 30, "rig1 landed and disarmed")
        t_off = time.monotonic()
        time.sleep(0.3)
        landed = near.ticks("rig1", t_off)
        assert landed and all(tm.u == (0.0, 0.0) for tm in landed)
        assert all(abs(v) <= V_MAX + 1e-6 for tm in near.ticks("rig1") for v in tm.u)

        t_back = time.monotonic()
        proxy.restore()
        wait_for(lambda: far.fresh("rig1"), 15, "rig1 back at the lobby")
        wait_for(lambda: any(t > t_back and key == k1.alive and "PUT" in kind for t, key, kind in far.alive),
                 5, "rig1's liveliness back at the lobby")
        back = time.monotonic() - t_back
        # the operator's stick reaches the rig again: the deadman lets go, and the operator may arm again
        wait_for(lambda: not near.tel["rig1"][-1][1].flags & F_DEADMAN, 5, "the stick arriving again")
        console.put(k1.arm, json.dumps(signed).encode())
        wait_for(lambda: near.tel["rig1"][-1][1].armed, 10, "rig1 armed again from the lobby")
        done.set()
        console.put(k1.kill, b"{}")
        wait_for(lambda: not near.tel["rig1"][-1][1].armed, 5, "rig1 killed from the lobby")
        assert all(abs(v) <= V_MAX + 1e-6 for tm in near.ticks("rig1") for v in tm.u)
        far.close()
        near.close()
    assert back < 10.0, f"rig1 took {back:.1f} s to come back"


def test_a_link_gone_silent_is_dropped_within_the_link_lease_and_comes_back(net):
    """A cable pulled closes nothing: only the routers' lease (the lab file's 1 s) notices."""
    access, eps, proxy = net["access"], net["eps"], net["proxy"]
    k1 = RigKeys("rig1")
    with open_session("client", connect=[eps["lobby"]], auth=access.credentials("console")) as console:
        far = Watch(console, ["rig1", "rig2"])
        wait_for(lambda: far.fresh("rig1") and far.fresh("rig2"), 60, "both rigs at the lobby")
        t0 = time.monotonic()
        proxy.stalled = True
        try:
            wait_for(lambda: any(t > t0 and key == k1.alive and "DELETE" in kind for t, key, kind in far.alive),
                     10, "the lobby losing rig1 over a silent link")
            lost = min(t for t, key, kind in far.alive if t > t0 and key == k1.alive) - t0
            assert far.fresh("rig2", 1.0)
        finally:
            proxy.stalled = False
        t1 = time.monotonic()
        wait_for(lambda: far.fresh("rig1", 0.3) and far.tel["rig1"][-1][0] > t1, 20, "rig1 back")
        far.close()
    assert lost < 2.0, f"a silent link took {lost:.2f} s to be dropped"
