"""Record a flight from the console, replay it with one command, and work its timeline in Chromium."""

from __future__ import annotations

import json
import time

from backend.bus import keys
from tests.app.conftest import open_console, read_lines, slider_thumb, wait_until
from tests.labproc import free_port, helilab, stop


def test_record_replay_and_drag_the_timeline(lab, browser):
    pg = open_console(browser, lab.url)
    k = keys.RigKeys("default")
    # record a short flight: Record in the browser, fly from the bus, Stop in the browser
    pg.get_by_text("Recording").first.click()
    pg.get_by_role("button", name="Record").click()
    wait_until(lambda: any(lab.recordings.glob("*.mcap")), what="a recording file")
    pg.get_by_role("button", name="Arm").click()
    lab.client.hold(k.joystick, {"x": 0.3, "y": -0.8, "held": True}, 3.0)
    pg.get_by_role("button", name="Stop").click()
    files = sorted(lab.recordings.glob("*.mcap"))
    pg.get_by_text("not recording").first.wait_for(timeout=10000)      # the recorder finalised the file
    pg.context.close()
    rec = files[-1]

    port = free_port()
    proc = helilab("replay", str(rec), "--connect", lab.endpoint, "--lab-config", str(lab.lab_config),
                   "--port", str(port), "--speed", "1")
    out: list[str] = []
    read_lines(proc, out)
    try:
        wait_until(lambda: any("replay console at http://" in ln for ln in out), timeout=40,
                   what="the replay console's URL")
        url = next(ln for ln in out if "replay console at" in ln).split("at ", 1)[1].strip()
        assert url == f"http://127.0.0.1:{port}"
        rig = next(ln for ln in out if " as rig " in ln).split("as rig '", 1)[1].split("'", 1)[0]
        statuses: list[dict] = []
        sub = lab.client.session.declare_subscriber(keys.RigKeys(rig).replay_status,
                                                    lambda s: statuses.append(json.loads(s.payload.to_bytes())))
        rp = open_console(browser, url)
        try:
            # a replay rig: no motor controls at all, the recording's configuration shown
            rp.get_by_text("REPLAY").first.wait_for(timeout=10000)
            for absent in ("Arm", "KILL", "Take off", "Land", "Apply"):
                assert rp.get_by_role("button", name=absent, exact=True).count() == 0, absent
            rp.get_by_text("lqr_i + derivative").first.wait_for(timeout=10000)   # the recorded configuration
            # it waited at 0 for this viewer: Play starts it
            wait_until(lambda: statuses, what="the replay's status")
            assert statuses[-1]["paused"] and statuses[-1]["t"] == 0.0, statuses[-1]
            assert any("paused at 0 until a viewer presses Play" in ln for ln in out), out
            rp.get_by_role("button", name="Play").click()
            wait_until(lambda: not statuses[-1]["paused"] and statuses[-1]["t"] > 0.0, what="playing from 0")
            # pause, then drag the timeline's thumb to about 3/4 of the recording
            rp.get_by_role("button", name="Pause").click()
            wait_until(lambda: statuses and statuses[-1]["paused"], what="paused")
            thumb = slider_thumb(rp, "Time [s]")
            track = thumb.locator("xpath=..")
            box, tb = track.bounding_box(), thumb.bounding_box()
            rp.mouse.move(tb["x"] + tb["width"] / 2, tb["y"] + tb["height"] / 2)
            rp.mouse.down()
            for i in range(1, 11):
                rp.mouse.move(box["x"] + box["width"] * 0.75 * i / 10, tb["y"] + tb["height"] / 2)
                rp.wait_for_timeout(30)
            rp.mouse.up()
            dur = statuses[-1]["duration"]
            wait_until(lambda: abs(statuses[-1]["t"] - 0.75 * dur) < 0.2 * dur, timeout=5,
                       what=f"the replay at 3/4 of {dur:.1f} s, got {statuses[-1]['t']:.2f}")
            # speed and play
            rp.locator(f'[id="{rp.locator("label", has_text="Speed").first.get_attribute("for")}"]').click()
            rp.get_by_role("option", name="2", exact=True).click()
            wait_until(lambda: statuses[-1]["speed"] == 2.0, what="the replay at speed 2")
            rp.get_by_role("button", name="Play").click()
            wait_until(lambda: not statuses[-1]["paused"], what="playing")
        finally:
            sub.undeclare()
            rp.context.close()
    finally:
        text = stop(proc, timeout=15)
    assert "Traceback" not in text and "AssertionError" not in text, text[-2000:]
