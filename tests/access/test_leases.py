"""The lease book: one operator, a queue, every way a lease ends, and a landing before each hand-over."""

from __future__ import annotations

import pytest

from backend.access.leases import Booking, LeaseBook, LeasePolicy

P = LeasePolicy(slot_s=600, warn_s=120, idle_s=180, grace_s=10, claim_s=60, landing_timeout_s=60)


def book(away: tuple[str, ...] = ()) -> LeaseBook:
    """A rig's lease book whose users have a console open, except those ``away``."""
    b = LeaseBook("default", P)
    for user in {"ann", "bob", "cid", "zed"} - set(away):
        b.browsers(user, 1, 0.0)
    return b


def test_the_first_user_gets_a_free_rig_and_the_next_one_queues():
    b = book()
    assert b.join("ann", "g1", 0) == [("grant", "ann", 1)]
    assert b.join("bob", "g2", 1) == [] and b.place("bob", 1) == 1
    assert b.join("cid", "g2", 2) == [] and b.place("cid", 2) == 2
    assert b.join("bob", "g2", 3) == [] and b.view(3)["queue"] == ["bob", "cid"]     # no double entry


@pytest.mark.parametrize("how,when,why", [
    ("expiry", 600.0, "expired"),
    ("idle", 180.0, "idle"),
    ("away", 30.0, "operator left"),
    ("release", 5.0, "released"),
    ("ta", 5.0, "a TA ended it"),
])
def test_every_end_lands_first_and_only_then_hands_over(how, when, why):
    b = book()
    b.join("ann", "g1", 0)
    b.join("bob", "g2", 0)
    if how in ("expiry",):
        for t in range(0, 600, 20):
            b.input("ann", float(t))
    if how == "away":
        b.browsers("ann", 0, 20.0)
        assert b.tick(29.0) == []           # within the grace period
    if how == "release":
        actions = b.leave("ann", when)
    elif how == "ta":
        actions = b.end(why, when)
    else:
        actions = [a for t in (when - 1, when) for a in b.tick(t) if a[0] != "warn"]
    assert actions == [("land", 1, why)]
    view = b.view(when)
    assert view["state"] == "landing" and view["operator"] == "ann" and view["epoch"] == 2
    assert b.tick(when + 5) == []           # nobody gets the rig in the air
    assert b.landed(when + 20) == [("checked",), ("grant", "bob", 3)]
    assert b.view(when + 20)["operator"] == "bob"


def test_input_keeps_a_lease_from_going_idle_and_a_warning_comes_two_minutes_before_the_end():
    b = book()
    b.join("ann", "g1", 0)
    warned = []
    for t in range(0, 600, 60):
        b.input("ann", float(t))
        warned += b.tick(float(t) + 1)
    assert warned == [("warn", "ann", 119.0)]
    b.extend(300, 590)
    assert b.tick(599) == [] and b.view(599)["time_left_s"] == pytest.approx(301)


def test_a_browser_back_within_the_grace_period_keeps_the_lease():
    b = book()
    b.join("ann", "g1", 0)
    b.browsers("ann", 0, 5)
    b.browsers("ann", 1, 12)
    assert b.tick(30) == [] and b.view(30)["state"] == "leased"


def test_a_landing_not_confirmed_in_time_kills_the_rig():
    b = book()
    b.join("ann", "g1", 0)
    b.leave("ann", 1)
    assert b.tick(30) == []
    assert b.tick(62) == [("kill", "the landing was not confirmed in time")]


def test_a_booked_group_has_priority_in_its_slot():
    b = book()
    b.bookings.append(Booking("g2", 100, 400))
    b.join("ann", "g1", 0)                     # before the slot: first come
    b.join("zed", "g1", 1)
    b.join("bob", "g2", 2)
    assert b.view(50)["queue"] == ["zed", "bob"]
    assert b.view(150)["queue"] == ["bob", "zed"]
    b.input("ann", 99)
    assert b.tick(100) == [("land", 1, "booked by group g2")]
    assert b.landed(110) == [("checked",), ("grant", "bob", 3)]
    b.leave("bob", 120)
    assert b.landed(130) == [("checked",)]                # zed is not in the booked group: waits for the slot's end
    assert b.tick(400) == [("grant", "zed", 5)]


def test_hand_to_puts_a_user_first_and_ends_the_lease():
    b = book()
    b.join("ann", "g1", 0)
    b.join("bob", "g1", 0)
    assert b.hand_to("cid", "g1", 5) == [("land", 1, "handed over")]
    assert b.landed(10) == [("checked",), ("grant", "cid", 3)] and b.view(10)["queue"] == ["bob"]


def test_epochs_only_grow():
    b = book()
    seen = [b.epoch]
    for i in range(5):
        b.join(f"u{i}", "g", i * 10.0)
        seen.append(b.epoch)
        b.leave(f"u{i}", i * 10.0 + 1)
        seen.append(b.epoch)
        b.landed(i * 10.0 + 2)
    assert seen == sorted(seen) and len(set(seen)) == len(seen)


def test_a_user_granted_the_rig_with_no_console_open_has_the_claim_period_to_open_one():
    b = book(away=("bob",))
    b.join("ann", "g1", 0)
    b.join("bob", "g2", 1)                    # queued from the lobby: no console open
    b.leave("ann", 10)
    assert b.landed(20) == [("checked",), ("grant", "bob", 3)]
    assert b.tick(20 + P.claim_s - 1) == []
    assert b.tick(20 + P.claim_s) == [("land", 3, "not claimed")]
    # one who opens the console meanwhile keeps it, and the grace period holds again once they leave
    b.landed(90)
    b.join("bob", "g2", 91)
    b.browsers("bob", 1, 100)
    assert b.tick(91 + P.claim_s + 1) == []
    b.browsers("bob", 0, 160)
    assert b.tick(160 + P.grace_s - 1) == [] and b.tick(160 + P.grace_s) == [("land", 5, "operator left")]


@pytest.mark.parametrize("claim, grace", [(1.0, 10.0), (60.0, 10.0)])
def test_the_claim_period_is_never_shorter_than_the_grace_period(claim, grace):
    b = LeaseBook("default", LeasePolicy(grace_s=grace, claim_s=claim))
    b.join("ann", "g1", 0)
    wait = max(claim, grace)
    assert b.tick(wait - 0.5) == [] and b.tick(wait) == [("land", 1, "not claimed")]


def test_a_policy_refuses_a_claim_period_out_of_range():
    with pytest.raises(ValueError, match="claim_s"):
        LeasePolicy(claim_s=float("nan"))


def test_a_presence_report_goes_stale_so_a_crashed_console_does_not_claim_for_ever():
    from backend.access.leases import PRESENT_S

    b = LeaseBook("default", P)
    b.browsers("ann", 1, 0.0)                 # ann's console said so once, then went silent
    b.join("ann", "g1", PRESENT_S + 1)
    assert b.tick(PRESENT_S + 1 + P.claim_s) == [("land", 1, "not claimed")]


# --- the hand-over fails closed: checked after every landing, quarantined when the check does not pass
def test_a_free_armed_rig_is_landed_before_anyone_gets_it():
    b = book()
    b.observe(True, "", 0.0)                  # armed while free (an open console, a take-off)
    assert b.join("ann", "g1", 1.0) == [("land", 0, "armed while free")]
    assert b.view(1.0)["state"] == "landing" and b.operator == ""
    assert b.tick(5.0) == [] and b.hand_to("bob", "g2", 6.0) == []       # no grant in the air, by anyone
    assert b.observe(False, "", 20.0) == [("checked",), ("grant", "bob", 2)]
    assert b.view(20.0)["queue"] == ["ann"]


def test_a_landed_rig_is_checked_and_granted_only_once_it_passes():
    b = book()
    b.join("ann", "g1", 0)
    b.join("bob", "g2", 0)
    b.observe(True, "", 1.0)
    b.leave("ann", 2.0)
    assert b.observe(False, "the rig is off the table", 10.0) == [("check", "the rig is off the table")]
    view = b.view(10.0)
    assert view["state"] == "checking" and view["reason"] == "the rig is off the table" and view["operator"] == ""
    assert b.observe(False, "the rig is off the table", 11.0) == []          # said once
    assert b.tick(10.0 + P.check_s - 1) == []
    assert b.observe(False, "", 12.0 + 10) == [("checked",), ("grant", "bob", 3)]


def handed_over_with(problem: str):
    """ann leaves, bob is next, and the rig shows ``problem`` at 2 s: its check has begun."""
    b = book()
    b.join("ann", "g1", 0)
    b.join("bob", "g2", 0)
    b.leave("ann", 1.0)
    b.observe(False, problem, 2.0)
    return b


def test_a_rig_that_fails_its_check_in_time_is_quarantined_until_a_ta_clears_it():
    b = handed_over_with("fault latched: stalled")
    assert b.tick(2.0 + P.check_s) == [("quarantine", "fault latched: stalled")]
    view = b.view(40.0)
    assert view["state"] == "quarantined" and view["reason"] == "fault latched: stalled"
    assert b.observe(False, "", 50.0) == [] and b.tick(60.0) == [] and b.join("cid", "g1", 61.0) == []
    assert b.hand_to("cid", "g1", 62.0) == [] and b.state == "quarantined"   # not even a TA's hand-over
    assert b.clear(70.0) == [("cleared", "fault latched: stalled"), ("grant", "cid", 3)]
    assert b.clear(71.0) == []                                               # nothing to clear


def test_a_cleared_rig_waives_the_named_problem_but_never_an_armed_rig():
    b = handed_over_with("fault latched: plant_fault")
    b.tick(40.0)
    assert b.state == "quarantined"
    b.observe(True, "fault latched: plant_fault", 41.0)                       # armed meanwhile
    assert b.clear(42.0) == [("cleared", "fault latched: plant_fault"), ("land", 2, "armed while free")]


def test_a_free_rig_with_a_problem_is_checked_before_a_grant_and_quarantined_if_it_stays():
    b = book()
    b.observe(False, "the rig's status was never heard", 0.0)
    assert b.join("ann", "g1", 1.0) == [("check", "the rig's status was never heard")]
    assert b.view(1.0)["state"] == "checking" and b.place("ann", 1.0) == 1
    assert b.tick(1.0 + P.check_s) == [("quarantine", "the rig's status was never heard")]


def test_a_hand_to_the_operator_holding_the_rig_changes_nothing():
    b = book()
    b.join("ann", "g1", 0)
    assert b.hand_to("ann", "g1", 5.0) == [] and b.view(5.0)["state"] == "leased" and b.epoch == 1


def test_a_policy_refuses_a_check_bound_out_of_range():
    with pytest.raises(ValueError, match="check_s"):
        LeasePolicy(check_s=0)
