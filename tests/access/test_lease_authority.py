"""The lease authority on an in-process bus with clocks the tests move: sign-in, the queue, the
hand-over after a landing, and every way a lease ends (slot, idle, grace, claim, a booked slot).

The service runs in this process on the peer of an in-process pair of Zenoh sessions; every
request goes from the client through its queryables, as a console's would. Leases count on a fake
monotonic clock, invites, bookings and the audit on a fake wall clock: the tests step
:meth:`AccessService.tick` instead of waiting. ``test_access_service.py`` runs each rule once in
real time against the real ``helilab access`` process.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from backend.access.service import REFUSALS_AUDITED
from backend.bus.messages import to_json
from tests.access.authority import AT_REST, FLYING, POLICY, Authority, running
from tests.labproc import ask, wait_for

@pytest.fixture
def authority(bus_pair, tmp_path) -> Iterator[Authority]:
    users = (("ann", "student", "g1"), ("bob", "student", "g2"), ("tess", "ta", ""))
    with running(bus_pair, tmp_path / "lab.db", "authority", users) as a:
        yield a


def test_sign_in_says_the_same_for_a_wrong_name_and_a_wrong_password(authority):
    console = authority.client
    wrong_pw = ask(console, authority.ak["signin"], {"name": "ann", "password": "nope nope", "client": "t1"})
    wrong_name = ask(console, authority.ak["signin"], {"name": "zoe", "password": "nope nope", "client": "t1"})
    assert wrong_pw == wrong_name == {"ok": False, "error": {"code": "signin", "field": "",
                                                             "message": "wrong name or password"}}
    for bad in (b"not json", b"[" * 100_000, to_json({"name": "x" * 10_000})):
        got = None
        for reply in console.get(authority.ak["signin"], payload=bad, timeout=5.0):
            got = json.loads((reply.ok or reply.err).payload.to_bytes())
        assert got and got["ok"] is False and got["error"]["code"] in ("malformed", "signin")


def test_a_lease_is_granted_queued_and_handed_over_after_a_landing(authority):
    a = authority
    ann, bob = a.signin("ann", "t2"), a.signin("bob", "t3")
    assert ann["ok"] and bob["ok"] and ann["user"]["role"] == "student"
    assert ask(a.client, a.ak["signin"], {"resume": ann["token"]})["user"]["name"] == "ann"    # a reload
    got = a.request(ann["token"], "join")
    assert got["lease"]["operator"] == "ann" and got["lease"]["state"] == "leased"
    epoch = got["lease"]["epoch"]
    got = a.request(bob["token"], "join")
    assert got["place"] == 1 and got["lease"]["queue"] == ["bob"]
    assert a.request(bob["token"], "end")["error"]["code"] == "role"
    # the rig says it flies: the lease ends, a landing is asked for, and bob waits until it is down
    a.says(FLYING)
    n = len(a.heard["manoeuvre"])
    a.request(ann["token"], "leave")
    wait_for(lambda: len(a.heard["manoeuvre"]) > n, 5, "the landing")
    assert a.heard["manoeuvre"][-1]["name"] == "land"
    a.later(5.0)
    assert a.view()["state"] == "landing"     # nobody gets the rig in the air
    a.says(AT_REST)
    a.later(0.5)
    a.published(lambda v: v["operator"] == "bob", "bob's lease")
    assert a.lease()["epoch"] > epoch + 1
    ask(a.client, a.ak["signin"], {"signout": bob["token"]})
    assert a.request(bob["token"], "leave")["error"]["code"] == "token"
    actions = [e["action"] for e in a.db.audit_entries(rig=a.rig)]
    for action in ("signed_in", "lease_granted", "lease_ended", "signed_out"):
        assert action in actions


def test_the_operator_going_away_ends_the_lease_after_the_grace_period(authority):
    a = authority
    tess = a.signin("tess", "t4")["token"]
    a.request(tess, "browsers", count=1)                    # her page, as a console says
    assert a.request(tess, "join")["lease"]["operator"] == "tess"
    a.later(POLICY.idle_s / 2)
    a.request(tess, "browsers", count=0)
    a.later(POLICY.grace_s - 0.5)
    assert a.view()["state"] == "leased" and a.view()["operator"] == "tess"       # within the grace period
    a.later(0.5)
    a.ended("operator left", "the grace period to end the lease")
    assert a.request(tess, "browsers", count="x")["ok"] is False


def test_a_browser_back_within_the_grace_period_keeps_the_lease(authority):
    a = authority
    ann = a.signin("ann")["token"]
    a.request(ann, "browsers", count=1)
    a.request(ann, "join")
    a.request(ann, "browsers", count=0)
    a.later(POLICY.grace_s - 1)
    a.request(ann, "browsers", count=2)                    # a reload: her page is back
    a.later(POLICY.grace_s * 3)
    assert a.view()["state"] == "leased" and a.view()["operator"] == "ann"


def test_a_lease_ends_when_its_slot_does_after_a_warning(authority):
    a = authority
    ann = a.signin("ann")["token"]
    a.request(ann, "browsers", count=1)
    a.request(ann, "join")
    for _ in range(int(POLICY.slot_s // 60) - 1):           # she flies on: only the slot ends it
        a.later(60.0)
        a.request(ann, "input")
    a.later(60.0 - 1)
    assert a.view()["state"] == "leased" and a.view()["time_left_s"] == pytest.approx(1.0)
    assert [e["detail"]["s_left"] for e in a.db.audit_entries(rig=a.rig) if e["action"] == "lease_warned"] \
        == [round(POLICY.warn_s)]
    a.later(1.0)
    a.ended("expired", "the slot's end")


def test_a_lease_without_input_ends_after_the_idle_limit(authority):
    a = authority
    ann = a.signin("ann")["token"]
    a.request(ann, "browsers", count=1)
    a.request(ann, "join")
    a.later(POLICY.idle_s - 1)
    assert a.view()["state"] == "leased"
    a.request(ann, "browsers", count=1)                    # an open page is no input
    a.later(1.0)
    a.ended("idle", "the idle lease to end")


def test_a_user_granted_the_rig_with_no_console_open_has_the_claim_period(authority):
    a = authority
    bob = a.signin("bob")["token"]
    assert a.request(bob, "join")["lease"]["operator"] == "bob"       # queued from the lobby: no console
    a.later(POLICY.claim_after_s - 1)
    assert a.view()["state"] == "leased"
    a.later(1.0)
    a.ended("not claimed", "the unclaimed lease to end")


def test_a_booking_in_wall_time_takes_the_rig_at_its_start_and_a_wall_clock_jump_ends_no_lease(authority):
    a = authority
    start = a.wall() + 600
    a.db.add_booking("g2", a.rig, start, start + 3600, "tess")
    a.svc.tick()                                            # the authority reads the bookings as it ticks
    ann = a.signin("ann")["token"]
    a.request(ann, "browsers", count=1)
    view = a.request(ann, "join")["lease"]
    assert view["operator"] == "ann" and view["next_booking"] == pytest.approx(start)      # wall time, shown
    a.wall.t += 7 * 3600                                    # the wall clock set on past the booking's end ...
    a.svc.tick()
    assert a.view()["state"] == "leased"                   # ... ends no lease: leases count on their own clock
    a.wall.t -= 7 * 3600
    assert a.view()["state"] == "leased"
    for _ in range(9):
        a.later(60.0)
        a.request(ann, "input")
    a.later(59.0)
    assert a.view()["state"] == "leased" and a.view()["booked_group"] == ""
    a.later(1.0)
    a.ended("booked by group g2", "the booked slot's start")


def test_every_audit_entry_is_published_and_recordings_are_audited(authority):
    a = authority
    a.later(1.0)
    got = a.signin("ann", "t9")
    wait_for(lambda: any(e["action"] == "signed_in" and e["detail"].get("client") == "t9" for e in a.heard["event"]), 5,
             "the sign-in published")
    a.request(got["token"], "join")
    for recording, name in ((True, "default-20261214-230000-000.mcap"), (False, "")):
        for _ in range(3):
            a.client.put(a.keys.record_status, to_json({"recording": recording, "file": name, "messages": 1}))
        wait_for(lambda: a.svc.recording[a.rig] == name, 5, "the recorder's status heard")
    wait_for(lambda: any(e["action"] == "recording_stopped" for e in a.heard["event"]), 5, "the recording's end audited")
    events = list(a.heard["event"])
    mine = [e for e in events if e["action"].startswith("recording_")]
    assert [e["action"] for e in mine] == ["recording_started", "recording_stopped"]    # once each, not per status
    assert all(e["detail"]["file"] == "default-20261214-230000-000.mcap" and e["rig"] == a.rig for e in mine)
    db_actions = [(e["user"], e["action"]) for e in a.db.audit_entries(rig=a.rig)]
    for e in events:                                   # what was published is what was written
        assert (e["user"], e["action"]) in db_actions
    assert all(set(e) == {"user", "rig", "time", "action", "detail"} for e in events)
    assert {e["time"] for e in events} == {a.wall()}   # audit times are wall time


# --- the hand-over fails closed -------------------------------------------------------------------
def actions(a: Authority) -> list[str]:
    return [e["action"] for e in a.db.audit_entries(rig=a.rig)]


def test_a_hand_to_on_a_free_armed_rig_lands_it_checks_it_and_only_then_grants(authority):
    a = authority
    tess, ann = a.signin("tess")["token"], a.signin("ann")["token"]
    a.says(FLYING)                                           # armed while free, after a take-off
    n = len(a.heard["manoeuvre"])
    got = a.request(tess, "hand_to", user="ann")             # ann was not queued: she is queued first
    assert got["ok"] and got["lease"]["state"] == "landing" and got["lease"]["operator"] == ""
    wait_for(lambda: len(a.heard["manoeuvre"]) > n, 5, "the landing")    # its put may come after the reply
    assert a.heard["manoeuvre"][-1]["name"] == "land"
    a.later(3.0)
    assert a.view()["state"] == "landing"                    # still armed 3 s later: nobody has it
    a.says({**AT_REST, "at_rest": False})                    # down and disarmed, but the arm still swings
    a.later(1.0)
    assert a.view()["state"] == "checking" and a.view()["reason"] == "the rig is not at rest on the table"
    a.says(AT_REST)
    a.later(0.5)
    a.published(lambda v: v["operator"] == "ann", "ann's lease after the check")
    assert a.request(ann, "browsers", count=1)["ok"]
    seen = actions(a)
    for step in ("hand_to", "lease_ended", "rig_checking", "rig_checked", "lease_granted"):
        assert step in seen
    assert [e for e in a.db.audit_entries(rig=a.rig) if e["action"] == "rig_checked"][-1]["detail"] \
        == {"faults": ["deadman"]}                           # a latched fault that does not stop it, named


def test_a_rig_that_fails_its_check_is_quarantined_and_only_a_ta_clears_it(authority):
    a = authority
    tess, ann, bob = (a.signin(n)["token"] for n in ("tess", "ann", "bob"))
    a.request(ann, "browsers", count=1)
    a.request(ann, "join")
    a.request(bob, "join")
    a.says({**AT_REST, "faults": ["stalled"]})                # the loop stalled: no hand-over
    a.request(ann, "leave")
    a.later(0.5)
    assert a.view()["state"] == "checking" and a.view()["reason"] == "fault latched: stalled"
    a.later(POLICY.check_s)
    a.published(lambda v: v["state"] == "quarantined", "the rig quarantined")
    assert a.lease()["reason"] == "fault latched: stalled" and a.lease()["operator"] == ""
    assert a.request(bob, "clear")["error"]["code"] == "role"
    a.says({**FLYING, "faults": ["stalled"]})
    refused = a.request(tess, "clear")
    assert refused["error"]["code"] == "armed" and "still armed" in refused["error"]["message"]
    assert a.view()["state"] == "quarantined"
    a.says({**AT_REST, "faults": ["stalled"]})
    stale = a.request(tess, "clear", epoch=a.view()["epoch"] - 1)     # a clear sent under an older lease
    assert stale["error"]["code"] == "no_lease" and a.view()["state"] == "quarantined"
    got = a.request(tess, "clear", epoch=a.view()["epoch"])
    assert got["ok"] and got["lease"]["operator"] == "bob"
    assert a.request(tess, "clear")["error"]["code"] == "malformed"    # nothing left to clear
    seen = actions(a)
    assert "rig_quarantined" in seen and "rig_cleared" in seen and seen.count("refused") >= 4


def test_bad_hand_overs_are_refused_audited_and_grant_nothing(authority):
    a = authority
    tess, ann = a.signin("tess")["token"], a.signin("ann")["token"]
    a.request(ann, "browsers", count=1)
    epoch = a.request(ann, "join")["lease"]["epoch"]
    for body, code in (({"user": "nobody"}, "malformed"), ({"user": "ann"}, "malformed"),
                       ({"user": "x" * 5000}, "malformed"), ({"user": "bob", "epoch": epoch + 7}, "no_lease")):
        got = a.request(tess, "hand_to", **body)
        assert got["ok"] is False and got["error"]["code"] == code, (body, got)
        a.later(1.0)                                         # the audit takes a few refusals a second
    assert a.request(ann, "hand_to", user="bob")["error"]["code"] == "role"
    assert a.request(ann, "leave", user="bob")["error"]["code"] == "token"     # ann's token, for bob
    a.later(1.0)
    assert a.request("forged-" + "x" * 40, "join")["error"]["code"] == "token"
    for _ in range(3 * REFUSALS_AUDITED):                    # a flood of forged requests: a few audited
        a.request("forged-" + "y" * 40, "join")
    assert a.view()["operator"] == "ann" and a.view()["epoch"] == epoch and a.view()["queue"] == []
    refusals = [e for e in a.db.audit_entries(rig=a.rig) if e["action"] == "refused"]
    assert {e["detail"]["code"] for e in refusals} == {"malformed", "no_lease", "role", "token"}
    assert {"?", "ann", "tess"} == {e["user"] for e in refusals}
    assert len(refusals) == 4 + 2 + REFUSALS_AUDITED


def test_a_browsers_report_sent_again_or_late_changes_nothing_and_a_join_from_a_page_is_presence(authority):
    a = authority
    ann = a.signin("ann")["token"]
    assert a.request(ann, "join", present=True)["lease"]["operator"] == "ann"   # no browsers report came first
    a.later(POLICY.claim_after_s + 1)
    assert a.view()["state"] == "leased"                     # her page is open: never "not claimed"
    a.request(ann, "browsers", count=2, source="console-1", seq=5)
    a.request(ann, "browsers", count=0, source="console-1", seq=4)   # an older report, arriving late
    a.later(POLICY.grace_s + 1)
    assert a.view()["state"] == "leased"
    assert a.request(ann, "browsers", count=1, seq=6)["error"]["code"] == "malformed"   # seq without source


def test_a_hash_in_progress_does_not_delay_a_browsers_report(authority, monkeypatch):
    import threading

    from argon2 import PasswordHasher

    import backend.access.passwords as passwords
    from backend.access.signins import QUEUE

    a = authority
    ann = a.signin("ann")["token"]
    release, hashing = threading.Event(), threading.Event()

    class SlowHasher(PasswordHasher):
        def verify(self, stored, password):            # a hash that lasts until the test releases it
            hashing.set()
            release.wait(30)
            return super().verify(stored, password)

    monkeypatch.setattr(passwords, "_HASHER", SlowHasher(time_cost=1, memory_cost=1024, parallelism=1))
    waiting = [threading.Thread(target=a.signin, args=("bob",), daemon=True) for _ in range(QUEUE + 1)]
    try:
        waiting[0].start()
        assert hashing.wait(10)
        got = a.request(ann, "browsers", count=1)         # answered while the hash is still running
        assert got["ok"] is True and not release.is_set()
        for t in waiting[1:]:
            t.start()
        wait_for(lambda: a.svc._signins._q.full(), 10, "the sign-in queue full")
        full = a.signin("bob")                               # a full queue answers at once
        assert full["ok"] is False and full["error"]["code"] == "throttled" and not release.is_set()
    finally:
        release.set()
        for t in waiting:
            t.join(30) if t.is_alive() else None


def test_end_and_extend_on_a_rig_nobody_holds_say_so_and_change_nothing(authority):
    """A TA's Extend on a free rig is not answered "extended": it is refused as ``not_leased``, the
    rig stays free, and a lease granted afterwards has its own full slot."""
    a = authority
    tess, ann = a.signin("tess")["token"], a.signin("ann")["token"]
    assert a.view()["state"] == "free"
    for do, extra in (("extend", {"seconds": 300}), ("end", {})):
        got = a.request(tess, do, **extra)
        assert got["ok"] is False and got["error"]["code"] == "not_leased", got
        assert "free" in got["error"]["message"]
    assert a.view()["state"] == "free"
    a.request(ann, "browsers", count=1)
    granted = a.request(ann, "join")["lease"]
    assert granted["operator"] == "ann" and granted["time_left_s"] <= POLICY.slot_s + 1
    assert a.request(tess, "extend", seconds=300)["lease"]["time_left_s"] > granted["time_left_s"] + 250
