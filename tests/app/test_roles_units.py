"""The console's roles without a browser: who is what under a lease, what each role's link lets
through to the bus (and with which epoch), the lease in words, the sign-in form's query, the
recordings a user may download and the audit table."""

from __future__ import annotations

import pytest

from app.web.recordings import download_name, mine
from app.web.roles import INPUT_EVERY_S, Account, ClientLink, Role, lease_text, role_of, warning
from app.web.signin import invite_token, signin_body
from app.web.ta import audit_table

ALICE = Account("alice", "student", "g1", "tok-a")
TESS = Account("tess", "ta", "", "tok-t")
LEASED = {"state": "leased", "operator": "alice", "epoch": 7, "time_left_s": 600.0, "queue": ["bob", "carl"]}


def key_of(epoch: int) -> str:
    return f"key-of-{epoch}"


class FakeRig:
    """What ClientLink forwards to: records each command with its epoch and lease key; the lease
    authority gives the key of the current lease to its operator alone (``keys_asked``)."""

    def __init__(self, lease: dict) -> None:
        self.lease, self.sent, self.asked, self.keys_asked = lease, [], [], []

    @property
    def lease_epoch(self):
        return self.lease.get("epoch") if self.lease else None

    def arm(self, who, epoch=None, lease=None): self.sent.append(("arm", epoch, lease))
    def kill(self, who, epoch=None): self.sent.append(("kill", epoch, None))
    def manoeuvre(self, name, epoch=None, lease=None): self.sent.append(("manoeuvre", epoch, lease))
    def record(self, start, epoch=None, lease=None): self.sent.append(("record", epoch, lease))
    def joystick(self, x, y, held, epoch=None, lease=None): self.sent.append(("joystick", epoch, lease))

    def set_config(self, patch, epoch=None, lease=None):
        self.sent.append(("config", epoch, lease))
        return {"ok": True}

    def calibration(self, body, epoch=None, lease=None):
        self.sent.append(("calibration", epoch, lease))
        return {"ok": True}

    def request(self, token, do, **kw):
        if do == "lease_key":
            self.keys_asked.append(token)
            lease = self.lease
            if lease.get("state") != "leased" or token != f"tok-{lease.get('operator', '')[:1]}":
                return {"ok": False, "error": {"code": "role", "message": "not the operator"}}
            return {"ok": True, "epoch": lease["epoch"], "lease_key": key_of(lease["epoch"])}
        self.asked.append((token, do, kw))
        return {"ok": True}


class Now:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Inline:
    """A pool that runs what it is given at once."""

    def submit(self, fn, *a, **kw):
        return fn(*a, **kw)


@pytest.mark.parametrize("account,lease,want", [
    (None, {}, Role("open")),
    (ALICE, LEASED, Role("operator")),
    (ALICE, {**LEASED, "state": "landing"}, Role("spectator")),
    (ALICE, {**LEASED, "operator": "bob"}, Role("spectator")),
    (TESS, LEASED, Role("spectator", ta=True)),
    (TESS, {**LEASED, "operator": "tess"}, Role("operator", ta=True)),
    (ALICE, {}, Role("spectator")),
])
def test_the_role_follows_the_lease(account, lease, want):
    assert role_of(account, lease) == want


COMMANDS = [("arm", lambda c: c.arm()), ("kill", lambda c: c.kill()), ("manoeuvre", lambda c: c.manoeuvre("land")),
            ("record", lambda c: c.record(True)), ("joystick", lambda c: c.joystick(0.5, 0.0, True)),
            ("config", lambda c: c.set_config({"mode": "lqr"}))]


@pytest.mark.parametrize("kind,send", COMMANDS)
@pytest.mark.parametrize("account,lease,passes,epoch", [
    (ALICE, LEASED, True, 7),                       # the operator, under her epoch
    (ALICE, {**LEASED, "operator": "bob"}, False, None),  # a spectator: nothing
    (None, {}, True, None),                         # an open console: no epoch
])
def test_a_command_passes_only_for_a_role_that_may_send_it_and_carries_the_epoch(kind, send, account, lease,
                                                                                   passes, epoch):
    rig = FakeRig(lease)
    send(ClientLink(rig, account, Inline()))
    key = key_of(epoch) if epoch is not None and kind != "kill" else None   # a kill needs no lease
    assert rig.sent == ([(kind, epoch, key)] if passes else [])
    assert rig.keys_asked == (["tok-a"] if passes and key else [])            # a spectator never asks


@pytest.mark.parametrize("kind,send", COMMANDS)
def test_a_ta_who_does_not_fly_may_kill_and_nothing_else(kind, send):
    rig = FakeRig(LEASED)
    send(ClientLink(rig, TESS, Inline()))
    assert rig.sent == ([("kill", 7, None)] if kind == "kill" else [])
    assert rig.keys_asked == []                             # a TA not flying never asks for the key
    assert [a[1] for a in rig.asked] == (["kill"] if kind == "kill" else [])     # audited by the authority


def test_a_refused_apply_says_why_and_operator_input_is_reported_at_most_once_a_second():
    rig, now = FakeRig({**LEASED, "operator": "bob"}), Now()
    reply = ClientLink(rig, ALICE, Inline(), clock=now).set_config({"mode": "lqr"})
    assert reply["ok"] is False and reply["error"]["code"] == "role"
    rig = FakeRig(LEASED)
    link = ClientLink(rig, ALICE, Inline(), clock=now)
    for _ in range(5):
        link.joystick(0.3, 0.0, True)
    now.t += INPUT_EVERY_S
    link.arm()
    assert [a[1] for a in rig.asked] == ["input", "input"]


def test_an_unknown_token_signs_the_page_out():
    gone = []
    rig = FakeRig(LEASED)
    rig.request = lambda token, do, **kw: {"ok": False, "error": {"code": "token", "message": "signed out"}}
    ClientLink(rig, ALICE, Inline(), on_expired=lambda: gone.append(1)).ask("join")
    assert gone == [1]


@pytest.mark.parametrize("lease,account,says", [
    (LEASED, ALICE, ["flown by you", "10:00 left", "queue: bob, carl"]),
    ({**LEASED, "queue": ["alice", "bob"]}, ALICE, ["flown by you"]),     # a stale queue: no place beside 'you'
    (LEASED, Account("carl", "student", "", "t"), ["flown by <b>alice</b>", "you are number 2"]),
    ({**LEASED, "state": "landing", "ended_why": "idle"}, ALICE, ["landing", "idle"]),
    ({"state": "free", "epoch": 3, "queue": []}, ALICE, ["free", "queue: empty"]),
    ({"state": "checking", "reason": "the rig is not at rest on the table", "queue": ["alice"]}, ALICE,
     ["being checked", "not at rest", "you are number 1"]),
    ({"state": "quarantined", "reason": "fault latched: <stalled>", "queue": []}, ALICE,
     ["out of service", "&lt;stalled&gt;", "teaching assistant must clear"]),
    ({}, ALICE, ["no lease authority"]),
])
def test_the_lease_in_words(lease, account, says):
    text = lease_text(lease, account)
    for s in says:
        assert s in text
    if lease.get("state") == "leased" and lease.get("operator") == account.name:
        assert "you are number" not in text
    assert "<script>" not in lease_text({**LEASED, "operator": "<script>", "queue": ["<script>"]}, ALICE)


@pytest.mark.parametrize("left,warned", [(600.0, False), (120.0, True), (5.0, True)])
def test_the_operator_is_warned_in_the_last_two_minutes(left, warned):
    assert warning({**LEASED, "time_left_s": left}, ALICE) is warned
    assert warning({**LEASED, "time_left_s": left}, TESS) is False


@pytest.mark.parametrize("name,password,invite,want", [
    ("alice", "pw", "", {"name": "alice", "password": "pw", "client": "b1"}),
    ("  alice ", "pw", "", {"name": "alice", "password": "pw", "client": "b1"}),
    ("", "", "http://h:8080/?invite=abc.def", {"invite": "abc.def", "client": "b1"}),
    ("", "", "abc.def", {"invite": "abc.def", "client": "b1"}),
    ("alice", "", "", "enter your name and password (or paste an invite link)"),
    ("x" * 10_000, "pw", "", "wrong name or password"),       # never sent: the same answer as a wrong one
])
def test_the_form_becomes_one_query(name, password, invite, want):
    assert signin_body(name, password, invite, "b1") == want


def test_a_pasted_invite_link_gives_its_token():
    assert invite_token("https://heli.example.org/?invite=T0K.S1G&x=1") == "T0K.S1G"
    assert invite_token("x" * 5000) == "x" * 2000


FILES = [{"name": "default-1.mcap", "operator": "alice"}, {"name": "default-2.mcap", "operator": "bob"},
         {"name": 3, "operator": "alice"}, "junk"]


@pytest.mark.parametrize("account,names", [(ALICE, ["default-1.mcap"]), (TESS, ["default-1.mcap", "default-2.mcap"]),
                                           (None, ["default-1.mcap", "default-2.mcap"])])
def test_a_student_gets_only_the_recordings_of_their_leases(account, names):
    assert [f["name"] for f in mine(FILES, account)] == names


def test_download_names_and_the_audit_table_escapes():
    assert download_name("default-1.mcap", "mat", b"MATLAB") == "default-1.mat"
    assert download_name("default-1.mcap", "csv", b"PK\x03\x04") == "default-1.zip"
    table = audit_table([{"t": 0, "user": "<b>x</b>", "action": "signed_in", "detail": {"client": "<i>"}}])
    assert "<b>x</b>" not in table and "&lt;b&gt;" in table and "signed_in" in table


class MovingLease(FakeRig):
    """A lease that moves between any two reads: the first read sees alice's lease, every later
    one the landing after it (a Zenoh thread swapping it in the middle of a command)."""

    def __init__(self) -> None:
        super().__init__(LEASED)
        self.reads = 0

    @property
    def lease(self):
        self.reads += 1
        return LEASED if self.reads == 1 else {"state": "landing", "operator": "", "epoch": 8, "queue": []}

    @lease.setter
    def lease(self, value):
        pass


@pytest.mark.parametrize("send", [lambda c: c.arm(), lambda c: c.kill(), lambda c: c.manoeuvre("land"),
                                  lambda c: c.record(True), lambda c: c.joystick(0.0, -1.0, True),
                                  lambda c: c.set_config({"mode": "lqr"})])
def test_a_command_takes_its_role_and_epoch_from_one_read_of_the_lease(send):
    rig = MovingLease()
    send(ClientLink(rig, ALICE, Inline(), clock=Now()))
    assert [epoch for _, epoch, _ in rig.sent] == [LEASED["epoch"]], rig.sent    # never the landing's 8


@pytest.mark.parametrize("account,replay,passes", [(None, False, True), (ALICE, False, False), (TESS, False, False),
                                                   (ALICE, True, True), (TESS, True, True)])
def test_replay_commands_pass_on_an_open_console_or_to_a_replays_signed_in_watchers(account, replay, passes):
    """A signed-in page of a live rig cannot work a timeline; a replay's console admits only its
    watchers (app.watchers), so there every signed-in page may."""
    sent = []

    class Rig(FakeRig):
        is_replay = replay

        def replay_cmd(self, **cmd): sent.append(cmd)

    link = ClientLink(Rig(LEASED), account, Inline(), clock=Now())
    link.replay_cmd(pause=True)
    assert sent == ([{"pause": True}] if passes else [])
    with pytest.raises(AttributeError):
        link.signin                                           # not passed on to a browser's link


def test_the_operators_key_is_asked_once_per_epoch_and_never_kept_for_another():
    rig, now = FakeRig(LEASED), Now()
    link = ClientLink(rig, ALICE, Inline(), clock=now)
    for _ in range(3):
        link.arm()
        link.joystick(0.1, 0.0, True)
    assert rig.keys_asked == ["tok-a"] and {s[2] for s in rig.sent} == {key_of(7)}
    rig.lease = {**LEASED, "epoch": 9}                       # a new lease of hers: its own key
    link.arm()
    assert rig.keys_asked == ["tok-a"] * 2 and rig.sent[-1] == ("arm", 9, key_of(9))
    rig.request = lambda token, do, **kw: {"ok": True, "epoch": 10, "lease_key": key_of(10)}
    rig.lease = {**LEASED, "epoch": 11}                      # the authority answers for another epoch
    link.arm()
    assert rig.sent[-1] == ("arm", 11, None)                 # sent without a key: the rig refuses it
