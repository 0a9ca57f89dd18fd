"""Sign-in in a real browser: a page that never signs in gets the form and no rig state at all
(counted from what its websocket receives), one message for a wrong name or password, a reload
stays signed in, Sign out returns to the form, an invite link signs a guest in, a phone-sized
touch page signs in and flies; and ``helilab up``'s first admin account."""

from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

from backend.access.db import LabDB
from backend.cli.net import _say_admin, prepare_access
from tests.app.conftest import (DESKTOP, PHONE, PILOT, PILOT_PASSWORD, RawPage, close_notices, new_page, open_console,
                                sign_in, text_box, wait_until)
from tests.labproc import ROOT

# what a page gets only with the rig: its scene nodes (the toolkit's own world axes aside) and plots
RIG_NODES = re.compile(r"^/(rig|ghost_estimate|ghost_reference|table|pilot)(/|$)")


SIGNED_STATE = {"CylinderMessage", "GuiUplotMessage", "SetOrientationMessage"}   # a signed-in page's scene, plots
FRAMES = 50                     # messages a signed-in page gets in about a second of flight


def rig_state(raw: RawPage) -> set[str]:
    """The types of the messages ``raw`` got that carry rig state: scene nodes of the rig, plots."""
    with raw._lock:
        return {str(m.get("type")) for m in raw.messages
                if RIG_NODES.match(str(m.get("name", ""))) or m.get("type") == "GuiUplotMessage"
                or "helilab-status" in str((m.get("props") or {}).get("content", ""))}


def fresh_page(browser, **kw):
    return new_page(browser, **({"viewport": DESKTOP} | kw))


def test_a_page_that_never_signs_in_gets_the_form_and_no_rig_state(lab, browser):
    raw = RawPage(lab.url)
    signed = RawPage(lab.url)
    pg = fresh_page(browser)
    try:
        pg.goto(lab.url)
        pg.get_by_role("button", name="Sign in").wait_for(timeout=30000)
        signed.sign_in(PILOT, PILOT_PASSWORD)
        wait_until(lambda: raw.find("GuiButtonMessage", "Sign in") is not None, 30, "the raw page's form")
        # the rig flies on meanwhile: the signed-in page gets its scene and plots, then a second of
        # telemetry frames more (every message to the pages goes out to both at once)
        wait_until(lambda: SIGNED_STATE <= rig_state(signed), 30, "the signed-in page's scene and plots")
        n = len(signed.messages)
        wait_until(lambda: len(signed.messages) >= n + FRAMES, 30, f"{FRAMES} more messages to the signed-in page")
        got = raw.types()
        assert "GuiButtonMessage" in got and "GuiTextMessage" in got, got          # the form
        assert rig_state(raw) == set(), f"rig state sent before sign-in: {sorted(got)}"
        assert raw.find("GuiButtonMessage", "Arm") is None, "motor controls sent before sign-in"
        for absent in ("Arm", "KILL", "Record", "Apply"):
            assert pg.get_by_role("button", name=absent, exact=True).count() == 0, absent
        assert pg.locator(".helilab-status").count() == 0
        masked = text_box(pg, "Password").evaluate("e => getComputedStyle(e).webkitTextSecurity")
        assert masked == "disc", "the password is shown as typed"
    finally:
        raw.close()
        signed.close()
        pg.context.close()


WRONG = [(PILOT, "not-the-password"), ("nobody-of-that-name", PILOT_PASSWORD), ("x'; DROP TABLE users; --", "a")]


def test_a_wrong_name_or_password_gets_one_message(lab, browser):
    """A wrong password, an unknown name and SQL in the name, tried one after another on one form as
    a person retries: the same message each time, the password box emptied, and no console."""
    pg = fresh_page(browser)
    try:
        pg.goto(lab.url)
        pg.get_by_role("button", name="Sign in").wait_for(timeout=30000)
        close_notices(pg)
        said = []
        for i, (name, password) in enumerate(WRONG):
            sign_in(pg, name, password, enter=i == len(WRONG) - 1)     # the last one sent with Enter
            wait_until(lambda: text_box(pg, "Password").input_value() == "", 15, "the reply (password emptied)")
            msg = pg.get_by_text("wrong name or password")
            msg.wait_for(timeout=15000)
            said.append(msg.inner_text())
            assert pg.locator(".helilab-status").count() == 0
        assert said == [said[0]] * len(WRONG), said
    finally:
        pg.context.close()


def test_a_reload_stays_signed_in_and_sign_out_returns_to_the_form(lab, browser):
    pg = open_console(browser, lab.url, fresh=True)       # its own session: it signs out
    try:
        assert "token" not in pg.url and "session" not in pg.url
        stored = pg.evaluate("Object.entries(localStorage).filter(([k]) => k.includes('helilab-session'))")
        assert len(stored) == 1 and len(stored[0][1]) >= 20, stored
        pg.reload()
        pg.locator(".helilab-status").first.wait_for(timeout=30000)
        assert pg.get_by_role("button", name="Sign in").count() == 0
        pg.get_by_role("button", name="Arm", exact=True).wait_for(timeout=15000)    # still the operator
        close_notices(pg)
        pg.get_by_role("button", name="Sign out").click()
        pg.get_by_role("button", name="Sign in").wait_for(timeout=15000)
        wait_until(lambda: pg.locator(".helilab-status").count() == 0, 10, "the console gone")
        assert pg.get_by_text("signed out").count()
        assert pg.evaluate("Object.keys(localStorage).filter(k => k.includes('helilab-session')).length") == 0
        pg.reload()                                           # the old token is gone: the form again
        pg.get_by_role("button", name="Sign in").wait_for(timeout=30000)
    finally:
        pg.context.close()


def test_an_invite_link_signs_a_guest_in(lab, browser):
    res = subprocess.run([sys.executable, "-m", "backend.cli", "invite", "--group", "g9", "--rig", "default",
                          "--from", "2020-01-01T00:00", "--to", "2099-01-01T00:00", "--url", lab.url,
                          "--lab-db", str(lab.data / "lab.db")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    link = res.stdout.strip()
    pg = fresh_page(browser)
    try:
        pg.goto(link)                                          # the link itself opens the console
        pg.get_by_role("button", name="Sign in").wait_for(timeout=30000)
        close_notices(pg)
        sign_in(pg, "", "", invite=link)
        pg.locator(".helilab-status").first.wait_for(timeout=30000)
        assert pg.get_by_role("button", name="Join queue").count() == 1          # a student: a spectator
    finally:
        pg.context.close()


def test_a_phone_sized_touch_page_signs_in_and_flies(lab, browser):
    pg = open_console(browser, lab.url, **PHONE)
    try:
        t0 = time.monotonic()
        pg.get_by_role("button", name="Arm", exact=True).tap()
        _, msg = lab.spy.wait("cmd/arm", lambda m: True, t0, 10)
        assert msg["epoch"] == lab.client.lease["epoch"]
        wait_until(lambda: lab.client.status[-1].get("armed"), 10, "armed from the phone")
        pg.get_by_role("button", name="KILL").tap()
        lab.spy.wait("cmd/kill", lambda m: True, t0, 10)
    finally:
        pg.context.close()


def test_the_first_start_makes_an_admin_and_later_starts_say_how_to_reset_it(tmp_path, capsys):
    access, password = prepare_access(tmp_path, "default")
    assert access.exists() and password
    _say_admin(password, tmp_path)
    first = capsys.readouterr().out
    assert f"sign in as admin with password {password}" in first and "helilab users passwd admin" in first
    db = LabDB(tmp_path / "lab.db")
    try:
        assert db.authenticate("admin", password)["role"] == "admin"
    finally:
        db.close()
    again_access, again = prepare_access(tmp_path, "default")
    assert again is None and again_access.read_bytes() == access.read_bytes()   # the same credentials
    _say_admin(again, tmp_path)
    later = capsys.readouterr().out
    assert password not in later and "helilab users passwd admin" in later


def test_my_recordings_list_and_download_as_mcap_csv_and_mat(lab, browser):
    pg = open_console(browser, lab.url)
    try:
        pg.get_by_text("Recording", exact=True).first.click()
        pg.get_by_role("button", name="Record").click()
        wait_until(lambda: any(lab.recordings.glob("*.mcap")), 30, "a recording file")
        pg.wait_for_timeout(2000)
        pg.get_by_role("button", name="Stop").click()
        pg.get_by_text("not recording").first.wait_for(timeout=30000)
        pg.get_by_text("Recordings", exact=True).first.click()
        pg.get_by_role("button", name="Refresh list").click()
        pg.get_by_text("recording(s)").first.wait_for(timeout=20000)
        newest = sorted(lab.recordings.glob("*.mcap"))[-1]
        for fmt, magic in (("MCAP", b"\x89MCAP"), ("CSV", b"PK"), ("MAT", b"MATLAB")):
            with pg.expect_download(timeout=120000) as dl:
                pg.get_by_role("button", name=fmt, exact=True).click()
            path = dl.value.path()
            assert dl.value.suggested_filename == newest.stem + {"MCAP": ".mcap", "CSV": ".zip", "MAT": ".mat"}[fmt]
            assert open(path, "rb").read(len(magic)) == magic, fmt
    finally:
        pg.context.close()
