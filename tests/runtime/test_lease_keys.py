"""The rig's side of the lease: a write that needs it is taken only with the current epoch and its
key, whoever sends it; the public epoch alone, a guessed key, an old lease's or another rig's is
refused ``no_lease`` and nothing is applied; a kill needs nothing. In process, with a fake clock."""

from __future__ import annotations

import json

import pytest

from backend.bus import commands
from backend.bus.commands import LeaseCheck, lease_key
from backend.control.faults import F_KILLED
from backend.control.pipeline import Pipeline
from backend.runtime.loop import RealtimeLoop
from backend.runtime.service import ConfigService
from plant.io.sim_plant import SimPlant
from plant.sim.simulator import SimConfig
from tests.runtime.test_config_input import ImmediateLoop
from tests.runtime.test_loop import Bus, FakeClock

SECRET = "the lab file's lease secret"
RIG = "default"
EPOCH = 5
KEY = lease_key(SECRET, RIG, EPOCH)
# what a write may carry instead of the current lease's epoch and key
NOT_THE_LEASE = {
    "nothing": {},
    "the public epoch alone": {"epoch": EPOCH},
    "a guessed key": {"epoch": EPOCH, "lease": "0" * 32},
    "a key of another secret": {"epoch": EPOCH, "lease": lease_key("another lab's secret", RIG, EPOCH)},
    "an old lease's key": {"epoch": EPOCH - 1, "lease": lease_key(SECRET, RIG, EPOCH - 1)},
    "the old key with the new epoch": {"epoch": EPOCH, "lease": lease_key(SECRET, RIG, EPOCH - 1)},
    "another rig's key": {"epoch": EPOCH, "lease": lease_key(SECRET, "rig2", EPOCH)},
    "a key that is no string": {"epoch": EPOCH, "lease": 12345},
    "an epoch that is true": {"epoch": True, "lease": KEY},
}


def check(epoch: int = EPOCH) -> LeaseCheck:
    c = LeaseCheck(SECRET, RIG)
    c.heard(json.dumps({"state": "leased", "operator": "ann", "epoch": epoch}).encode())
    return c


def test_a_lease_key_is_32_hex_characters_of_its_secret_rig_and_epoch():
    assert len(KEY) == 32 and int(KEY, 16) >= 0
    others = {lease_key(SECRET, RIG, EPOCH + 1), lease_key(SECRET, "rig2", EPOCH), lease_key("x", RIG, EPOCH)}
    assert KEY not in others and len(others) == 3
    assert lease_key(SECRET, RIG, EPOCH) == KEY              # the same for the authority and the rig


def test_the_expected_key_is_made_once_per_epoch_heard_and_never_by_a_check(monkeypatch):
    made = []
    real = commands.lease_key
    monkeypatch.setattr(commands, "lease_key", lambda *a: made.append(a) or real(*a))
    c = LeaseCheck(SECRET, RIG)
    assert c.refusal(EPOCH, KEY) == "no lease was heard yet" and c.epoch == -1
    for _ in range(5):                                       # 2 Hz: the same lease again and again
        c.heard(json.dumps({"state": "leased", "epoch": EPOCH}).encode())
    c.heard(b"not json")
    c.heard(b'{"epoch": -3}')
    assert made == [(SECRET, RIG, EPOCH)] and c.epoch == EPOCH
    for _ in range(100):
        assert c.refusal(EPOCH, KEY) == ""
    assert made == [(SECRET, RIG, EPOCH)]
    c.heard(json.dumps({"state": "landing", "epoch": EPOCH + 1}).encode())
    assert len(made) == 2 and c.refusal(EPOCH, KEY) != ""    # the landing's epoch: the operator's key is void


@pytest.fixture
def loop(rig, default_design):
    clk = FakeClock()
    lp = RealtimeLoop(SimPlant(rig, default_design.dt, SimConfig()), Pipeline(default_design), Bus(),
                      default_design.dt, spin_s=0.0, clock=clk.clock, sleep=clk.sleep)
    lp.lease = check()
    return lp


def send(lp: RealtimeLoop, kind: str, body: dict) -> None:
    lp.submit(kind, json.dumps(body).encode())
    lp.run(duration=0.01)


def rejections(lp: RealtimeLoop) -> list[dict]:
    return [e for e in lp.bus.events if e.get("event") == "rejected"]


@pytest.mark.parametrize("carried", NOT_THE_LEASE.values(), ids=NOT_THE_LEASE.keys())
def test_an_arm_without_the_leases_key_is_refused(loop, carried):
    send(loop, "arm", carried)
    assert not loop.pipe.armed
    (rej,) = rejections(loop)
    code = "malformed" if carried.get("lease") == 12345 or carried.get("epoch") is True else "no_lease"
    assert rej["command"] == "arm" and rej["code"] == code, rej
    if code == "no_lease":
        assert "only the holder of the rig's lease" in rej["error"]


def test_the_leases_epoch_and_key_arm_and_fly_and_a_kill_needs_nothing(loop):
    send(loop, "arm", {"epoch": EPOCH, "lease": KEY})
    assert loop.pipe.armed and rejections(loop) == []
    send(loop, "joystick", {"x": 0.1, "y": 0.0, "held": True, "epoch": EPOCH, "lease": KEY})
    send(loop, "manoeuvre", {"name": "land", "epoch": EPOCH, "lease": KEY})
    assert [e for e in rejections(loop) if e["code"] == "no_lease"] == []
    send(loop, "kill", {})                                   # no epoch, no key: it still kills
    assert loop.pipe.latched & F_KILLED and not loop.pipe.armed
    assert any(e.get("event") == "killed" for e in loop.bus.events)


@pytest.mark.parametrize("kind,body", [("joystick", {"x": 0.5, "y": -0.5, "held": True}),
                                       ("reference", {"e_c": 0.1}), ("manoeuvre", {"name": "takeoff"})])
def test_every_command_but_kill_needs_the_key(loop, kind, body):
    send(loop, kind, {**body, "epoch": EPOCH})
    assert [(r["command"], r["code"]) for r in rejections(loop)] == [(kind, "no_lease")]


# --- the configuration service ---------------------------------------------------------------
@pytest.fixture
def service(default_design):
    svc = ConfigService(default_design, ImmediateLoop(), None, lambda obj: None)
    svc.lease = check()
    return svc


def ask(service: ConfigService, kind: str, body: dict) -> tuple[bool, dict]:
    ok, data = service.answer(json.dumps(body).encode(), kind)
    return ok, json.loads(data)


@pytest.mark.parametrize("who", ["observer", "recorder"])
def test_the_issues_attack_a_set_with_the_public_epoch_changes_nothing(service, who):
    """The read-only identities may ask ``config``: a set there is refused whatever it carries, and
    on ``config/set`` (which the router keeps from them) the public epoch alone is no lease."""
    before = service.design
    ok, reply = ask(service, "config", {"set": {"mode": "pd"}, "epoch": EPOCH})
    assert not ok and reply["error"]["code"] == "malformed" and "config/set" in reply["error"]["message"]
    ok, reply = ask(service, "config", {"set": {"mode": "pd"}, "epoch": EPOCH, "lease": KEY})
    assert not ok and reply["error"]["field"] == "set"       # not even with the key: reads are reads
    ok, reply = ask(service, "config/set", {"set": {"mode": "pd"}, "epoch": EPOCH})
    assert not ok and reply["error"]["code"] == "no_lease"
    assert service.design is before and service.control.sent == []


@pytest.mark.parametrize("carried", [c for c in NOT_THE_LEASE.values()], ids=NOT_THE_LEASE.keys())
def test_a_configuration_change_without_the_leases_key_is_refused(service, carried):
    ok, reply = ask(service, "config/set", {"set": {"mode": "pd"}, **carried})
    assert not ok and reply["error"]["code"] == "no_lease", reply
    assert service.control.sent == [] and service.design.config.mode != "pd"


def test_the_lease_holder_applies_and_reads_stay_open(service):
    ok, now = ask(service, "config", {})
    assert ok and now["version"] == 0
    ok, reply = ask(service, "design", {"preview": {"mode": "pd"}})          # a preview applies nothing
    assert ok and service.control.sent == []
    ok, reply = ask(service, "config/set", {"set": {"mode": "pd"}, "epoch": EPOCH, "lease": KEY})
    assert ok and reply["config"]["mode"] == "pd" and service.version == 1
    ok, reply = ask(service, "config/set", {"set": {"mode": "lqr"}, "epoch": EPOCH, "lease": KEY, "extra": 1})
    assert not ok and reply["error"]["code"] == "malformed"


def test_an_open_rig_takes_a_set_without_a_lease(default_design):
    svc = ConfigService(default_design, ImmediateLoop(), None, lambda obj: None)
    ok, reply = ask(svc, "config/set", {"set": {"mode": "pd"}})
    assert ok and reply["config"]["mode"] == "pd"
