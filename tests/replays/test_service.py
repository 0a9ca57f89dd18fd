"""The replay service on a bus (one peer session, no router): hostile requests refused with a clear
error, a user's right checked with the lease authority (a real one, on a lab database of its own),
and the lobby's side (:class:`app.lobby.replays.ReplayDesk`) following a start to its console's
address, a second replay replacing the first, all slots busy, and stops."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import zenoh

from app.lobby.replays import ReplayDesk
from backend.access.db import LabDB
from backend.access.service import AccessService
from backend.bus.keys import lab_key
from backend.bus.messages import to_json
from backend.bus.session import open_session
from backend.replays.pool import ReplaySettings, ReplaySlots
from backend.replays.service import ReplayService
from tests.labproc import free_port, wait_for

RIGS = ["rig5", "rig6"]
ANNS = "rig5-20261210-100000-000.mcap"
BOBS = "rig5-20261211-100000-000.mcap"


def serving_stand_in(argv):
    """``helilab replay`` as far as the service sees it: a web server on the slot's port, until SIGINT."""
    port = argv[argv.index("--port") + 1]
    return subprocess.Popen([sys.executable, "-m", "http.server", port, "--bind", "127.0.0.1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("replays")
    db = LabDB(d / "lab.db")
    tokens = {}
    for name, role in (("ann", "student"), ("bob", "student"), ("tess", "ta")):
        tokens[name] = db.create_session(db.add_user(name, role, "g1" if role == "student" else ""))
    for i, (file, op) in enumerate(((ANNS, "ann"), (BOBS, "bob"))):
        db.index_recording("rig5", file, 1.7e9 + i, operator=op, duration_s=5.0)
    fetched, failing = [], []

    def fetch(rig: str, file: str) -> bytes:
        fetched.append((rig, file))
        if failing:
            raise OSError(failing[0])
        return b"MCAP"

    with open_session("peer", listen=[f"tcp/127.0.0.1:{free_port()}"]) as session:
        authority = AccessService(session, db, RIGS, secret=b"s" * 32)
        ports = [free_port(), free_port()]
        pool = ReplaySlots([(p, f"http://127.0.0.1:{p}") for p in ports], d / "files",
                           ReplaySettings((), None, idle_s=60.0), launch=serving_stand_in)
        svc = ReplayService(session, pool, RIGS, fetch=fetch)
        desk = ReplayDesk(session)
        try:
            yield {"session": session, "tokens": tokens, "pool": pool, "desk": desk, "fetched": fetched,
                   "failing": failing}
        finally:
            desk.close()
            svc.close()
            authority.close()
            db.close()


def ask(lab, kind: str, payload: bytes | dict) -> dict:
    """The one reply's JSON, read without the functions under test: an answer a Zenoh reply, a
    refusal a Zenoh error reply of the one shape."""
    raw = payload if isinstance(payload, bytes) else to_json(payload)
    replies = list(lab["session"].get(lab_key(f"replay_{kind}"), payload=raw, timeout=10.0))
    assert len(replies) == 1
    body = json.loads((replies[0].ok or replies[0].err).payload.to_bytes())
    assert (replies[0].ok is not None) is body["ok"], body
    if not body["ok"]:
        assert set(body) == {"ok", "error"} and set(body["error"]) == {"code", "field", "message"}, body
    return body


def start(lab, user: str, file: str, token_of: str | None = None) -> tuple[list[str], dict]:
    states: list[str] = []
    final = lab["desk"].start(user, lab["tokens"][token_of or user], "rig5", file,
                              lambda reply: states.append(reply["state"]), closed=lambda: False)
    return states, final


def good(**kw) -> dict:
    return {"user": "ann", "token": "t" * 20, "rig": "rig5", "file": ANNS} | kw


@pytest.mark.parametrize("kind, body, words, field", [
    ("start", {}, "missing: user, token, rig, file", "user"),
    ("start", good(extra=1), "unknown: 'extra'", "extra"),
    ("start", good(user="../ann"), "user: must be 1-64", "user"),
    ("start", good(user=["ann"]), "user: must be 1-64", "user"),
    ("start", good(user="a" * 65), "user: must be 1-64", "user"),
    ("start", good(token=""), "'token' must be", "token"),
    ("start", good(token="t" * 513), "'token' must be", "token"),
    ("start", good(token="tök"), "'token' must be", "token"),
    ("start", good(token=7), "'token' must be", "token"),
    ("start", good(rig="rig9"), "'rig' must be a rig of this lab", "rig"),
    ("start", good(rig="../rig5"), "'rig' must be a rig of this lab", "rig"),
    ("start", good(rig={"x": 1}), "'rig' must be a rig of this lab", "rig"),
    ("start", good(file="../lab-access.json"), "is not a recording of rig 'rig5'", "file"),
    ("start", good(file="rig6-20261210-100000-000.mcap"), "is not a recording of rig 'rig5'", "file"),
    ("start", good(file=ANNS + "\n"), "is not a recording of rig 'rig5'", "file"),
    ("stop", {"user": "ann", "token": "t", "slot": 0, "claim": 1}, "'slot' must be an integer 1..16", "slot"),
    ("stop", {"user": "ann", "token": "t", "slot": True, "claim": 1}, "'slot' must be an integer", "slot"),
    ("stop", {"user": "ann", "token": "t", "slot": "1", "claim": 1}, "'slot' must be an integer", "slot"),
    ("stop", {"user": "ann", "token": "t", "slot": 1, "claim": -1}, "'claim' must be an integer", "claim"),
    ("list", {"all": True}, "unknown: 'all'", "all"),
    ("start", b"not json", "JSON", ""),
    ("start", b"[1, 2]", "object", ""),
    ("start", to_json(good(file="x" * 5000)), "4096", ""),
    ("start", b"[" * 100_000 + b"]" * 100_000, "4096", ""),                 # deep, and over the size
    ("start", b'{"user": ' + b"[" * 40 + b"]" * 40 + b"}", "deep", ""),
    ("stop", b'{"user": "ann", "token": "t", "slot": 1' + b"0" * 400 + b', "claim": 1}', "401 digits", ""),
    ("stop", b'{"user": "ann", "token": "t", "slot": NaN, "claim": 1}', "finite", ""),
    ("list", b'{"x": Infinity}', "finite", ""),
])
def test_a_hostile_request_is_refused_with_what_is_wrong(lab, kind, body, words, field):
    reply = ask(lab, kind, body)
    assert reply["ok"] is False and reply["error"]["code"] == "malformed", reply
    assert reply["error"]["field"] == field, reply
    assert words in reply["error"]["message"], reply
    assert lab["pool"].busy() == 0 and not lab["fetched"]            # nothing claimed, nothing fetched


@pytest.mark.parametrize("user, file, token_of, code, field", [
    ("ann", BOBS, "ann", "recording", "file"),         # someone else's recording
    ("ann", ANNS, "bob", "user", "user"),              # a session that is not the named user's
])
def test_a_user_may_replay_only_their_own_recordings_in_their_own_name(lab, user, file, token_of, code, field):
    states, final = start(lab, user, file, token_of)
    assert states == [] and final["ok"] is False and final["error"]["code"] == code, final
    assert final["error"]["field"] == field, final
    assert lab["pool"].busy() == 0 and not lab["fetched"]


def test_a_forged_session_is_refused(lab):
    final = lab["desk"].start("ann", "forged-token", "rig5", ANNS, lambda _: None, closed=lambda: False)
    assert final["error"]["code"] == "user" and "sign in first" in final["error"]["message"]
    assert final["error"]["field"] == "token"


def test_a_start_is_followed_to_its_console_replaced_by_the_users_next_and_stopped_by_its_owner_only(lab):
    states, first = start(lab, "ann", ANNS)
    assert states == ["fetching", "starting"] and first["ok"] and first["state"] == "ready", first
    slot, url = first["slot"], first["url"]
    assert url == lab["pool"].slots[slot - 1].url and first["idle_s"] == 60.0 and not first["replaced"]
    assert lab["fetched"][-1] == ("rig5", ANNS)
    listed = ask(lab, "list", {})
    assert {"slot": slot, "url": url, "owner": "ann", "claim": first["claim"]} in listed["slots"]
    lab["desk"].poll(now=1e9)
    wait_for(lambda: lab["desk"].slots == 2, 5, "the lobby's list of the slots")
    assert not lab["desk"].ended(slot, first["claim"], since=0.0)

    _, again = start(lab, "ann", ANNS)                                   # the same user again: replaces the first
    assert again["ok"] and again["replaced"] and again["slot"] == slot and again["claim"] == first["claim"] + 1
    lab["desk"].poll(now=2e9)
    wait_for(lambda: lab["desk"].ended(slot, first["claim"], since=0.0), 5, "the first replay ended")

    _, tess = start(lab, "tess", BOBS)                                   # staff may replay anyone's
    assert tess["ok"] and tess["slot"] != slot
    _, full = start(lab, "bob", BOBS)
    assert full["error"] == {"code": "busy", "field": "", "message": "all 2 replay slots are busy: try again later (a replay "
                                                                   "ends when nobody has had its console open for a while)"}
    stop = {"slot": slot, "claim": again["claim"]}
    assert ask(lab, "stop", {"user": "bob", "token": lab["tokens"]["bob"], **stop}) == {"ok": True, "stopped": False}
    assert ask(lab, "stop", {"user": "ann", "token": lab["tokens"]["bob"], **stop})["error"]["code"] == "user"
    assert ask(lab, "stop", {"user": "ann", "token": lab["tokens"]["ann"], **stop}) == {"ok": True, "stopped": True}
    lab["pool"].release(*lab["pool"].claim("tess")[:2])
    assert lab["pool"].busy() == 0


def test_a_start_that_fails_after_its_first_step_ends_with_an_error_reply(lab):
    lab["failing"].append("the disk is full")
    try:
        body = {"user": "ann", "token": lab["tokens"]["ann"], "rig": "rig5", "file": ANNS}
        replies = list(lab["session"].get(lab_key("replay_start"), payload=to_json(body), timeout=10.0,
                                          consolidation=zenoh.ConsolidationMode.NONE))
    finally:
        lab["failing"].clear()
    assert [r.ok is not None for r in replies] == [True, False]           # fetching, then the refusal
    assert json.loads(replies[0].ok.payload.to_bytes())["state"] == "fetching"
    assert json.loads(replies[1].err.payload.to_bytes()) == {
        "ok": False, "error": {"code": "failed", "field": "", "message": "the disk is full"}}
    assert lab["pool"].busy() == 0                                        # the slot is released
