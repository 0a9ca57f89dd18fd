"""A replay's console without a browser: who may watch one, the idle clock that ends it, and a
replay console that asks the lab rig's lease authority for sign-ins and nobody for leases (the
replay service's slot pool is tested in ``tests/replays``)."""

from __future__ import annotations

import types

import pytest

from app.console.consoles import Consoles
from app.console.link import RigLink
from app.web.roles import Account
from app.web.watchers import IdleClock, may_watch, refusal_html

OWNER = Account("sam", "student", "g1", "tok-s")
OTHER = Account("sue", "student", "g1", "tok-u")
TA = Account("tess", "ta", "", "tok-t")
ADMIN = Account("root", "admin", "", "tok-r")


@pytest.mark.parametrize("account,allowed", [(OWNER, True), (OTHER, False), (TA, True), (ADMIN, True), (None, False)])
def test_only_the_owner_and_staff_may_watch_a_replay(account, allowed):
    assert may_watch(account, "sam") is allowed


def test_a_console_for_no_one_in_particular_admits_everyone():
    assert may_watch(OTHER, None) and may_watch(None, None)


def test_the_refusal_names_the_owner_escaped():
    assert "this replay belongs to sam" in refusal_html("sam")
    out = refusal_html("<b>x</b>")
    assert "<b>x</b>" not in out and "&lt;b&gt;x&lt;/b&gt;" in out


def test_the_idle_clock_counts_from_the_start_and_from_the_last_page_leaving():
    clock = IdleClock(120.0, now=0.0)
    assert not clock.expired(0, 119.0) and clock.expired(0, 120.0)       # started with nobody
    clock = IdleClock(120.0, now=0.0)
    assert not clock.expired(1, 100.0) and not clock.expired(2, 500.0)   # watched: never
    assert not clock.expired(0, 619.0) and clock.expired(0, 620.0)       # 120 s after the last left
    with pytest.raises(ValueError):
        IdleClock(0.0)


def test_only_a_page_in_the_console_counts_as_watching_and_a_replays_consoles_report_no_browsers():
    consoles = Consoles(leases=False)
    for i in range(3):
        consoles.connected(i)
    assert consoles.watching() == 0               # at the sign-in form: keeps no replay running
    gone = []
    consoles.refuse(2, [types.SimpleNamespace(remove=lambda: gone.append(2))])
    consoles.unrefuse(2)
    assert gone == [2] and consoles.watching() == 0

    reports = []
    page = types.SimpleNamespace(account=OWNER, link=types.SimpleNamespace(
        report=lambda do, body: reports.append(do), ask=lambda do, **kw: reports.append(do)))
    assert consoles.add(2, page) and consoles.watching() == 1
    assert not consoles.add(7, page) and consoles.watching() == 1     # a page that left while it signed in
    consoles.report_browsers(page)
    consoles.report_browsers(page, wait=True)
    consoles.report_operator_browsers({"state": "leased", "operator": "sam", "queue": []})
    assert reports == []
    consoles.pop(2, gone=True)
    assert consoles.watching() == 0


class _Now:
    """A pool that runs what it is given at once."""

    def submit(self, fn, *args):
        fn(*args)


@pytest.mark.parametrize("reply, ended", [
    ({"ok": True, "user": {"name": "sam", "role": "student"}}, False),
    ({"ok": False, "error": {"code": "token", "message": "signed out or expired"}}, True),
    ({"ok": False, "error": {"code": "timeout", "message": "the lease authority did not answer"}}, False),
])
def test_a_replays_browsers_sessions_are_asked_again_and_an_ended_one_goes_back_to_the_form(reply, ended):
    asked, expired = [], []
    link = types.SimpleNamespace(signin=lambda body: asked.append(body) or reply)
    consoles = Consoles(leases=False)
    consoles.connected(1)
    page = types.SimpleNamespace(account=OWNER, closed=False,
                                 link=types.SimpleNamespace(on_expired=lambda: expired.append(1)))
    consoles.add(1, page)
    consoles.recheck_sessions(link, _Now())
    assert asked == [{"resume": OWNER.token, "client": "replay console"}]
    assert expired == ([1] if ended else [])     # a lease authority that did not answer ends nothing


class Asked:
    """The part of a Zenoh session a RigLink uses: its queries are recorded (and time out)."""

    def __init__(self) -> None:
        self.asked: list[str] = []

    def declare_publisher(self, key, **_):
        return self

    def declare_subscriber(self, key, callback):
        return self

    def get(self, key, payload=None, timeout=None):
        self.asked.append(str(key))
        return []


def test_a_replay_console_signs_in_at_the_lab_rig_and_asks_nobody_for_leases():
    bus = Asked()
    link = RigLink(bus, "replay-slot1", signin_rig="rig1")
    link.signin({"resume": "t"})
    reply = link.request("tok", "browsers", count=1)
    assert bus.asked == ["helilab/rig1/access/signin"]
    assert not reply["ok"] and reply["error"]["code"] == "replay"
    live = RigLink(Asked(), "rig1")
    live.signin({"resume": "t"})
    live.request("tok", "join")
    assert live.session.asked == ["helilab/rig1/access/signin", "helilab/rig1/access/request"]


def test_presence_and_input_are_asked_again_when_unanswered_and_nothing_else_is():
    """``browsers`` and ``input`` change nothing when sent twice: a lease authority that did not
    answer (a busy machine) is asked again; a join, which is no such request, is asked once."""
    from app.console.link import RETRIES

    bus = Asked()                                   # nobody answers: every ask times out
    link = RigLink(bus, "rig1")
    for do in ("browsers", "input"):
        bus.asked.clear()
        reply = link.request("tok", do, count=1) if do == "browsers" else link.request("tok", do)
        assert reply["error"]["code"] == "timeout" and bus.asked == ["helilab/rig1/access/request"] * RETRIES
    bus.asked.clear()
    link.request("tok", "join")
    assert bus.asked == ["helilab/rig1/access/request"]
