"""What a spectator's page receives through a whole session: an operator arms, flies, records,
stops and lists the recordings, while a student's page (a raw websocket, every message it gets
kept) watches. It must receive no other user's recording names, anywhere in any message (a
hidden widget's properties reach the page too), no control its role cannot use (not even hidden),
and show only what the console page's roles table lists for a spectator."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

from tests.app.conftest import RawPage, add_user, open_console, wait_until

PASSWORD = "a-spectator-password"
# the console page's roles table (docs/students/console.md), a spectator's row, as the page's sections and their labelled controls
# (markdown and HTML carry no label; None: any control but those of a design's buttons)
SPECTATOR_SEES: dict[str, set[str] | None] = {
    "Status": {"Join queue", "Leave queue", "Sign out"},
    "Video": {"Enlarge", "Hide video", "Show video"},
    "View": {"View", "Camera"},
    "Live plots": {"Live plots", "Pause (this browser)", "Window [s]"},
    "Tuning": None,
    "Recordings": {"Recordings", "Refresh list", "File", "Download"},
}
NEVER = {"Arm", "KILL", "Manoeuvre", "Release", "Session", "Design", "Recording", "Teaching assistant"}
NEVER_SENT = NEVER | {"Operator", "Calibration", "Zero encoders", "Rig file"}   # not even made hidden


def made_labels(messages: list[dict]) -> set[str]:
    """The label of every GUI element any of ``messages`` made, shown or hidden, removed later or not."""
    return {str(m["props"]["label"]) for m in messages if str(m.get("type", "")).startswith("Gui")
            and isinstance(m.get("props"), dict) and m["props"].get("label")}


def strings(obj: Any) -> Iterator[str]:
    """Every string in a decoded message, keys and values, at any depth."""
    if isinstance(obj, str):
        yield obj
    elif isinstance(obj, (bytes, bytearray)):
        yield bytes(obj).decode("latin-1")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from strings(k)
            yield from strings(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from strings(v)


def visible_controls(messages: list[dict]) -> set[tuple[str, str]]:
    """(section, label) of every GUI element a page shows at the end of ``messages``: made, not
    removed, visible, in visible containers up to the root; its section is its outermost labelled
    container (a folder, or a tab of a panel), or its own label at the top."""
    props: dict[str, dict] = {}
    parent: dict[str, str] = {}
    tab_label: dict[str, str] = {}
    for m in messages:
        t, uuid = str(m.get("type", "")), m.get("uuid")
        if t.startswith("Gui") and t != "GuiUpdateMessage" and isinstance(m.get("props"), dict) and uuid:
            props[uuid] = dict(m["props"])
            parent[uuid] = m.get("container_uuid", "root")
        elif t == "GuiUpdateMessage" and uuid in props:
            props[uuid].update(m.get("updates") or {})
        elif t == "GuiRemoveMessage":
            props.pop(uuid, None)
    for uuid, p in props.items():                       # a tab's container: its group or panel, its label
        for tab, label in zip(p.get("_tab_container_ids") or (), p.get("_tab_labels") or ()):
            parent[tab], tab_label[tab] = uuid, str(label)

    def section(uuid: str) -> str | None:
        """The outermost label above ``uuid`` (itself included); None if hidden or removed on the way."""
        top = None
        for _ in range(64):
            if uuid == "root":
                return top
            if uuid in tab_label:
                top = tab_label[uuid]
            elif uuid not in props or props[uuid].get("visible", True) is False:
                return None
            elif props[uuid].get("label"):
                top = str(props[uuid]["label"])
            uuid = parent.get(uuid, "")
        return None

    return {(sec, str(p["label"])) for u, p in props.items() if p.get("label") and (sec := section(u)) is not None}


def test_a_spectator_page_gets_no_other_users_recording_and_only_what_its_role_lists(lab, browser):
    add_user(lab.data, "sam", "student", PASSWORD)
    raw = RawPage(lab.url)
    pg = open_console(browser, lab.url)          # the lab's admin, who holds the lease
    try:
        raw.sign_in("sam", PASSWORD)
        before = set(lab.recordings.glob("*.mcap"))
        pg.get_by_role("button", name="Arm", exact=True).click()
        wait_until(lambda: lab.client.status and lab.client.status[-1].get("armed"), 10, "armed")
        pg.get_by_text("Recording", exact=True).first.click()
        pg.get_by_role("button", name="Record").click()
        end = time.monotonic() + 3.0
        while time.monotonic() < end:            # flies while it records
            pg.keyboard.press("w")
            pg.wait_for_timeout(40)
        wait_until(lambda: set(lab.recordings.glob("*.mcap")) - before, 30, "a recording file")
        new = (set(lab.recordings.glob("*.mcap")) - before).pop().name
        pg.get_by_text(new).first.wait_for(timeout=20000)        # the operator's page names it
        pg.get_by_role("button", name="Stop").click()
        pg.get_by_text("not recording").first.wait_for(timeout=30000)
        pg.get_by_text("Recordings", exact=True).first.click()
        pg.get_by_role("button", name="Refresh list").click()
        pg.get_by_text("recording(s)").first.wait_for(timeout=20000)
        time.sleep(3.0)                          # a few refreshes more reach both pages
        names = {n for p in lab.recordings.glob("*.mcap") for n in (p.name, p.stem)}
        assert names, "nothing recorded"
        with raw._lock:
            got = list(raw.messages)
        leaked = {n for s in (s for m in got for s in strings(m)) for n in names if n in s}
        assert leaked == set(), f"another user's recording names reached the spectator's page: {sorted(leaked)}"
        made = made_labels(got)
        assert made & NEVER_SENT == set(), f"controls the spectator cannot use reached its page: {sorted(made & NEVER_SENT)}"
        assert {"Join queue", "Camera", "Live plots"} <= made, sorted(made)      # what it may use did
        shown = visible_controls(got)
        assert {sec for sec, _ in shown} <= set(SPECTATOR_SEES), sorted(shown)
        assert {label for _, label in shown} & NEVER == set(), sorted(shown)
        extra = {(sec, label) for sec, label in shown if SPECTATOR_SEES[sec] is not None
                 and label not in SPECTATOR_SEES[sec]}
        assert extra == set(), f"the spectator's page shows what its role's row does not list: {sorted(extra)}"
    finally:
        raw.close()
        pg.context.close()
