"""One browser's motor controls and recorder, made only for a role that uses them.

A hidden widget still reaches its page (its label, its callbacks' ids), so a spectator's page is
sent none: the Operator folder (Arm, KILL, Take off and Land, Release) and the Recording folder are
made when the browser's role comes to use them and removed when it no longer does. KILL is made
for every role that may kill (an operator, a TA); the rest only for who flies.
"""

from __future__ import annotations

from typing import Any, Callable

import viser

from app.web.roles import Role


class MotorControls:
    """The Operator folder inside ``container`` at ``order``, and the Recording folder at the
    top level. ``arm``, ``kill``, ``manoeuvre``, ``release`` and ``record`` are what the buttons
    call; ``release`` only where the page has an account (a lease to leave)."""

    def __init__(self, client: viser.ClientHandle, container: Any, order: float,
                 actions: dict[str, Callable[..., None]], account: bool) -> None:
        self.client, self.container, self.order = client, container, order
        self.actions, self.account = actions, account
        self.folder: Any = None
        self.kill: Any = None
        self.recording: Any = None
        self.rec_md: Any = None
        self._made: tuple[bool, bool] = (False, False)      # (kills, flies) the controls were made for

    def follow(self, role: Role | None) -> None:
        """Make or remove what ``role`` uses (None: nothing, a replay)."""
        want = (bool(role and role.kills), bool(role and role.flies))
        if want == self._made:
            return
        self.remove()
        self._made = want
        kills, flies = want
        if kills:
            self._operator(flies)
        if flies:
            self._recorder()

    def _operator(self, flies: bool) -> None:
        gui, act = self.client.gui, self.actions
        with self.container:
            self.folder = gui.add_folder("Operator", order=self.order, expand_by_default=True)
        with self.folder:
            if flies:
                arm = gui.add_button("Arm", color="green", hint="enable the motors (the rig starts disarmed)")
                arm.on_click(lambda _: act["arm"]())
            self.kill = gui.add_button("KILL", color="gray", hint="motors off, latched until Arm (space)")
            self.kill.on_click(lambda _: act["kill"]())
            if flies:
                man = gui.add_button_group("Manoeuvre", options=("Take off", "Land"))
                man.on_click(lambda ev: act["manoeuvre"]("takeoff" if ev.target.value == "Take off" else "land"))
            if flies and self.account:
                release = gui.add_button("Release", hint="land and hand the rig to the next")
                release.on_click(lambda _: act["release"]())

    def _recorder(self) -> None:
        gui = self.client.gui
        self.recording = gui.add_folder("Recording", order=5, expand_by_default=False)
        with self.recording:
            rec = gui.add_button_group("Session", options=("Record", "Stop"))
            rec.on_click(lambda ev: self.actions["record"](ev.target.value == "Record"))
            self.rec_md = gui.add_markdown("")

    def remove(self) -> None:
        """Take every control this made off the page."""
        for handle in (self.folder, self.recording):
            if handle is not None:
                handle.remove()
        self.folder = self.kill = self.recording = self.rec_md = None
        self._made = (False, False)

    def show(self, armed: bool, recorder: Callable[[], str]) -> None:
        """KILL's colour and label for ``armed``; the recorder's text (``recorder()``, asked only
        where the folder exists). Each property is sent only when it changes."""
        if self.kill is not None:
            _set(self.kill, "color", "red" if armed else "gray")
            _set(self.kill, "label", "KILL (motors on)" if armed else "KILL")
        if self.rec_md is not None:
            _set(self.rec_md, "content", recorder())


def _set(handle: Any, attr: str, value: Any) -> None:
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)
