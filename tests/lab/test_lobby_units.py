"""The lobby's parts without a browser: cards, filters, the pose sketch, what the bus may tell it
(hostile payloads dropped, the last good state kept, liveliness followed), its arguments, and
the lease authority's list of the lab index by role."""

from __future__ import annotations

import argparse
import json
import math
import time

import pytest

from app.lobby.main import LabLink, rig_url
from app.lobby.state import LabWatch, RigView, card_html, matches, overview_html, pose_svg
from backend.access.db import LabDB
from backend.access.service import AccessService, access_keys
from backend.bus.keys import RigKeys
from backend.bus.replies import LabError, error_reply
from tests.labproc import peer, wait_for

LEASED = {"state": "leased", "operator": "ann", "queue": ["bob"], "time_left_s": 75.0, "epoch": 3}


def view(**kw) -> RigView:
    base = dict(rig="rig1", console="http://127.0.0.1:8081", alive=True, camera=True, fresh=True, lease={"state": "free"})
    return RigView(**(base | kw))


@pytest.mark.parametrize("v, which, me, shown", [
    (view(), "free", "ann", True),
    (view(lease=LEASED), "free", "ann", False),
    (view(lease={"state": "free", "queue": ["bob"]}), "free", "ann", False),
    (view(lease={"state": "free", "booked_group": "g4"}), "free", "ann", False),
    (view(alive=False), "free", "ann", False),
    (view(lease=LEASED), "mine", "ann", True),
    (view(lease=LEASED), "mine", "bob", True),
    (view(lease=LEASED), "mine", "cid", False),
    (view(lease=LEASED), "mine", "", False),
    (view(lease={"state": "free", "next_booking": 1e9}), "booked", "x", True),
    (view(), "booked", "x", False),
    (view(alive=False), "all", "x", True),
])
def test_the_filters_pass_the_cards_they_name(v, which, me, shown):
    assert matches(v, which, me) is shown


@pytest.mark.parametrize("v, state", [(view(alive=False), "offline"), (view(fresh=False), "silent"),
                                      (view(), "free"), (view(lease=LEASED), "leased"),
                                      (view(alive=False, lease=LEASED), "offline")])
def test_a_card_says_offline_before_anything_else(v, state):
    assert v.state == state
    assert f'data-state="{state}"' in card_html(v, "ann")


@pytest.mark.parametrize("camera, seen, down", [(False, False, False), (True, True, False), (False, True, True)])
def test_camera_down_only_of_a_rig_whose_camera_was_heard(camera, seen, down):
    """A lab without a camera shows no "camera down" on its cards; a camera that went away does."""
    assert ("camera down" in card_html(view(camera=camera, camera_seen=seen), "ann")) is down


def test_a_card_escapes_what_the_bus_says_and_links_only_web_addresses():
    hostile = "<script>alert(1)</script>"
    v = view(lease={**LEASED, "operator": hostile, "queue": [hostile]}, faults=("killed",), camera=False,
             camera_seen=True)
    out = card_html(v, "ann")
    assert "<script>" not in out and "&lt;script&gt;" in out
    assert "faults: killed" in out and "camera down" in out
    assert 'href="http://127.0.0.1:8081"' in out
    assert "href" not in card_html(view(console="javascript:alert(1)"), "ann")
    assert "<script>" not in overview_html([v])


@pytest.mark.parametrize("pose, lines", [(None, 1), ((0.1, 0.2, 1.0), 4), ((math.nan, 0.0, 0.0), 1),
                                         ((0.0, math.inf, 0.0), 1)])
def test_the_pose_sketch_draws_the_rig_only_from_finite_angles(pose, lines):
    svg = pose_svg(pose)
    assert svg.startswith("<svg") and svg.count("<line") == lines and "nan" not in svg and "inf" not in svg


@pytest.mark.parametrize("text, ok", [("rig1=http://127.0.0.1:8081", True), ("RIG1=https://h.example.org", True),
                                      ("rig1", False), ("rig1=ftp://x", False), ("a/b=http://x", False),
                                      ("rig1=http://" + "x" * 600, False)])
def test_the_lobby_takes_rigs_only_as_name_and_web_address(text, ok):
    if ok:
        name, url = rig_url(text)
        assert name == name.lower() and url.startswith("http")
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            rig_url(text)


@pytest.fixture(scope="module")
def session():
    with peer() as (s, _):
        yield s


def test_the_watch_keeps_the_last_good_lease_and_follows_liveliness(session):
    watch = LabWatch(session, {"rig9": "http://127.0.0.1:1"})
    k = RigKeys("rig9")
    try:
        assert watch.view("rig9").state == "offline"
        session.put(k.access_lease, json.dumps(LEASED))
        wait_for(lambda: watch.view("rig9").lease.get("operator") == "ann", 5, "the lease")
        for bad in (b"not json", b"[1, 2]", json.dumps({"state": "mine", "queue": []}).encode(),
                    json.dumps({"state": "free", "queue": "everyone"}).encode(), b"{" + b" " * 70000 + b"}"):
            session.put(k.access_lease, bad)
        session.put(k.health, json.dumps({"lateness_p99_ms": float("nan")}).replace("NaN", "1e999"))
        time.sleep(0.5)
        assert watch.view("rig9").lease == LEASED and watch.view("rig9").lateness_ms is None
        token = session.liveliness().declare_token(k.alive)
        wait_for(lambda: watch.view("rig9").alive, 5, "the rig's token")
        token.undeclare()
        wait_for(lambda: not watch.view("rig9").alive, 2, "the token gone")
        assert not watch.view("rig9").camera_seen               # no camera heard: none expected
        cam = session.liveliness().declare_token(k.camera_alive)
        wait_for(lambda: watch.view("rig9").camera, 5, "the camera's token")
        cam.undeclare()
        wait_for(lambda: not watch.view("rig9").camera, 2, "the camera's token gone")
        assert watch.view("rig9").camera_seen                   # it had one: now it is down
        session.put(k.access_event, json.dumps({"user": "tess", "time": 1.0, "action": "killed", "detail": "x"}))
        wait_for(lambda: watch.audit_entries(), 5, "the audit entry")
        assert watch.audit_entries()[0] == {"t": 1.0, "user": "tess", "rig": "rig9", "action": "killed", "detail": {}}
    finally:
        watch.close()


def test_lab_link_refuses_rigs_outside_the_lab(session):
    link = LabLink(session, None, ["rig1"])
    assert link.request("rig7", "t", "join")["error"]["code"] == "malformed"


def test_the_lease_authority_lists_the_index_by_role(session, tmp_path):
    db = LabDB(tmp_path / "lab.db")
    ann = db.add_user("ann", "student", "g1", "", "ann's password")
    tess = db.add_user("tess", "ta", "", "", "tess's password")
    for i, op in enumerate(("ann", "bob")):
        db.index_recording("rig5", f"rig5-2026121{i}-100000-000.mcap", 1.7e9 + i, operator=op, duration_s=5.0)
    svc = AccessService(session, db, ["rig5"], secret=b"s" * 32)
    key = access_keys("rig5")["request"]

    def ask(token: str) -> dict:
        for reply in session.get(key, payload=json.dumps({"token": token, "do": "recordings"}).encode(), timeout=5):
            return json.loads((reply.ok or reply.err).payload.to_bytes())
        raise TimeoutError(key)

    try:
        mine = ask(db.create_session(ann))
        everyone = ask(db.create_session(tess))
        assert [r["operator"] for r in mine["recordings"]] == ["ann"]
        assert sorted(r["operator"] for r in everyone["recordings"]) == ["ann", "bob"]
        assert ask("forged")["error"]["code"] == "token"
    finally:
        svc.close()
        db.close()


class FakeLab:
    """What a lobby page asks of the lab, written down."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def kill(self, rig: str) -> None:
        self.calls.append(("kill", rig))

    def request(self, rig: str, token: str, do: str, **extra) -> dict:
        self.calls.append((do, rig))
        return {"ok": True}

    def queue_of(self, rig: str) -> list[str]:
        return ["bob"]


def page_of(role: str):
    from types import SimpleNamespace

    from app.lobby.page import LobbyPage
    from app.web.roles import Account

    ns = SimpleNamespace(account=Account("sam", role, "", "tok"), lab=FakeLab(), cards={"rig1": None, "rig2": None},
                         ta_message=SimpleNamespace(content=""), message=SimpleNamespace(content=""))
    ns._staff = lambda: LobbyPage._staff(ns)
    return LobbyPage, ns


@pytest.mark.parametrize("action", ["Kill", "End", "Extend 5 min", "Hand to next"])
def test_a_students_forged_ta_click_reaches_nothing(action):
    LobbyPage, ns = page_of("student")
    LobbyPage.kill_all(ns)
    LobbyPage.lease_action(ns, "rig1", action)
    assert ns.lab.calls == []


@pytest.mark.parametrize("rig, action, calls", [
    ("rig1", "Kill", [("kill", "rig1"), ("kill", "rig1")]), ("rig2", "End", [("end", "rig2")]),
    ("rig1", "Extend 5 min", [("extend", "rig1")]), ("rig1", "Hand to next", [("hand_to", "rig1")]),
    ("rig9", "Kill", []), ("rig1", "Explode", [])])
def test_a_tas_lease_actions_go_to_the_named_rig_only(rig, action, calls):
    LobbyPage, ns = page_of("ta")
    LobbyPage.lease_action(ns, rig, action)
    assert ns.lab.calls == calls


def test_kill_all_kills_every_rig_before_it_writes_the_audit():
    LobbyPage, ns = page_of("admin")
    LobbyPage.kill_all(ns)
    assert ns.lab.calls == [("kill", "rig1"), ("kill", "rig2"), ("kill", "rig1"), ("kill", "rig2")]
    assert "killed 2 rigs" in ns.ta_message.content


def test_the_lobby_draws_every_signed_in_page_each_frame_and_one_pages_trouble_stops_none(session):
    from types import SimpleNamespace

    from app.lobby.main import Lobby

    drawn: list[list[str]] = []

    class Page:
        closed = False

        def __init__(self, fails: bool) -> None:
            self.fails = fails

        def refresh(self, views, audit) -> None:
            if self.fails:
                raise RuntimeError("this page's trouble")
            drawn.append([v.rig for v in views])

    lobby = Lobby(session, {"rig9": "http://127.0.0.1:1", "rig8": "http://127.0.0.1:2"})
    try:
        assert lobby.frame() == 0 and drawn == []            # nobody signed in: nothing drawn
        ok = Page(False)
        lobby.pages.update({1: Page(True), 2: ok})
        assert lobby.frame() == 1 and drawn == [["rig9", "rig8"]]
        lobby.on_disconnect(SimpleNamespace(client_id=2))
        assert ok.closed and 2 not in lobby.pages and lobby.frame() == 0 and len(drawn) == 1
        assert lobby.replays.slots == 0                       # no replay service: no Replay button
    finally:
        lobby.close()
    with pytest.raises(ValueError):
        Lobby(session, {})


@pytest.mark.parametrize("final, said", [
    (error_reply(LabError("all 2 replay slots are busy: try again later", code="busy")),
     "all 2 replay slots are busy: try again later"),
    (error_reply(LabError("the replay's console did not start: try again", code="console")),
     "the replay's console did not start: try again"),
    (error_reply(LabError("x is not one of sam's recordings", "file", "recording")),
     "replay failed: x is not one of sam's recordings"),
    (error_reply(LabError("the replay service did not answer", code="timeout")),
     "replay failed: the replay service did not answer"),
    (error_reply(LabError("stopped meanwhile", code="moved")), "before"),
    ({"ok": True, "state": "ready", "slot": 1, "claim": 4, "url": "javascript:alert(1)"},
     "replay failed: the replay service's answer is not one"),
    ({"ok": True, "state": "ready", "slot": 2, "claim": 4, "url": "http://h/replay/2/", "idle_s": 120.0},
     "the replay is ready (slot 2): only you and the TAs may watch it (it asks for your sign-in unless the lab "
     "has one address), and it ends once nobody has had it open for 120 s"),
])
def test_a_replays_last_word_is_said_on_the_page_as_before(final, said):
    from types import SimpleNamespace

    from app.lobby.page import LobbyPage

    ns = SimpleNamespace(rec_message=SimpleNamespace(content="before"), replay_link=SimpleNamespace(content=""),
                         replay=None)
    LobbyPage._replay_said(ns, "rig1/<b>f</b>", final)
    assert ns.rec_message.content == said
    if said.startswith("the replay is ready"):
        assert ns.replay[:2] == (2, 4) and 'href="http://h/replay/2/"' in ns.replay_link.content
        assert "&lt;b&gt;f&lt;/b&gt;" in ns.replay_link.content
    else:
        assert ns.replay is None and ns.replay_link.content == ""


@pytest.mark.parametrize("state", ["checking", "quarantined"])
def test_a_checked_or_quarantined_rig_shows_its_reason_on_its_card_and_in_the_ta_table(state):
    from app.web.ta import lease_check_html

    lease = {"state": state, "operator": "", "queue": ["bob"], "epoch": 4, "reason": "fault latched: <stalled>"}
    v = view(lease=lease)
    assert v.state == state and v.reason == "fault latched: <stalled>"
    card, table = card_html(v, "ann"), overview_html([v])
    assert f'data-state="{state}"' in card and "fault latched: &lt;stalled&gt;" in card
    assert f"{state} (fault latched: &lt;stalled&gt;)" in table
    console = lease_check_html(lease)
    assert f'data-state="{state}"' in console and "fault latched: &lt;stalled&gt;" in console
    assert lease_check_html({"state": "leased", "reason": "x"}) == "" and view(lease=LEASED).reason == ""
