"""Messages tied to a lease (app.web.notes): gone once the lease they speak of moves on, never
because the bus lags the reply."""

from __future__ import annotations

import threading

from app.web.notes import LeaseNote

LANDING = {"epoch": 4, "state": "landing", "operator": ""}
BOBS = {"epoch": 5, "state": "leased", "operator": "bob"}


def test_a_note_stays_while_its_lease_lands_and_goes_once_the_next_user_has_the_rig():
    note = LeaseNote()
    note.say("the rig goes to bob once it has landed", LANDING)
    assert note.text({"epoch": 4, "state": "leased", "operator": "alice"}) == "the rig goes to bob once it has landed"
    assert note.text(LANDING) == "the rig goes to bob once it has landed"      # heard: the bus caught up
    assert note.text(LANDING) == "the rig goes to bob once it has landed"
    assert note.text(BOBS) == ""
    assert note.text(LANDING) == ""                                           # gone for good


def test_a_later_epoch_drops_a_note_whose_lease_the_page_never_heard():
    note = LeaseNote()
    note.say("the rig is yours", {"epoch": 7, "state": "leased", "operator": "ann"})
    assert note.text({"epoch": 6, "state": "free", "operator": ""}) == "the rig is yours"     # the bus lags
    assert note.text({"epoch": 8, "state": "leased", "operator": "bob"}) == ""


def test_a_note_not_tied_to_a_lease_stays_until_the_next_and_hostile_epochs_are_no_numbers():
    note = LeaseNote()
    note.say("pick one of your recordings first")
    assert note.text(BOBS) == note.text(LANDING) == "pick one of your recordings first"
    note.say("refused", {"epoch": True, "state": "free"})
    assert note.text({"epoch": 9, "state": "free"}) == "refused"          # True is no epoch to compare with
    note.say("", None)
    assert note.text(BOBS) == ""


def test_notes_said_and_read_from_many_threads_stay_whole():
    note, stop, seen = LeaseNote(), threading.Event(), set()

    def sayer(i: int) -> None:
        while not stop.is_set():
            note.say(f"message {i}", {"epoch": i, "state": "leased", "operator": f"u{i}"})

    def reader() -> None:
        while not stop.is_set():
            seen.add(note.text({"epoch": 2, "state": "leased", "operator": "u2"}))

    threads = [threading.Thread(target=sayer, args=(i,)) for i in range(3)] + [threading.Thread(target=reader)]
    for th in threads:
        th.start()
    stop.wait(1.0)
    stop.set()
    for th in threads:
        th.join()
    assert seen <= {"", "message 0", "message 1", "message 2"} and "message 2" in seen
