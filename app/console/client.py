"""Each browser's own controls: the pinned status bar with Arm, KILL, Take off and Land, the
lease and its queue, camera presets, the stick, the recorder, the replay timeline, the tuning
panel, the user's recordings and, for teaching assistants, their panel.

Built per client (viser client handles) once the browser has signed in; what it offers follows
the browser's role (:mod:`app.roles`) live, as the lease moves: a spectator's page is sent no
motor control, recorder, design button, calibration or stick (:mod:`app.console.motors`: they are
made when the role comes to use them), and every command is checked again by the link when sent.
A replay rig gets none of them either. Callbacks stay short: they
change the draft configuration, queue work on the pool, send a command or set a property.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import viser

from app.console.calibrate import CalibrationPanel
from app.console.live_view import ClientScene
from app.console.motors import MotorControls
from app.console.plots import PlotPanel
from app.web.notes import LeaseNote
from app.web.recordings import OwnNames, RecordingsPanel
from app.web.roles import ClientLink, Role, lease_text, warning
from app.console.scene import CAMERA_PRESETS, DEFAULT_PRESET, camera_view
from app.console.stick import PilotStick, keys_not_camera
from app.web.ta import TAPanel
from app.console.tuning import TuningPanel
from app.console.video import VideoPanel

log = logging.getLogger(__name__)
ARM_REFUSAL_S = 3.0      # the rig's refusal of an Arm this soon after this page's click is said on it


def is_phone(client: viser.ClientHandle, wait_s: float = 3.0) -> bool:
    """A narrow or portrait view (from the page's first camera message, awaited briefly)."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            return client.camera.image_width < 700 or client.camera.aspect < 1.0
        except AssertionError:          # no camera message yet
            time.sleep(0.05)
    return False


class ClientConsole:
    """One browser's panel. ``link`` is this browser's :class:`~app.roles.ClientLink` (its account
    and role); ``replay``: the rig is a replay (no operator controls); ``sign_out``: what the
    Sign out button calls (None: an open console, no button)."""

    def __init__(self, client: viser.ClientHandle, link: ClientLink, pool: ThreadPoolExecutor,
                 replay: bool = False, sign_out: Callable[[], None] | None = None) -> None:
        self.client, self.link, self.pool = client, link, pool
        self.account = link.account
        self.who = f"browser {client.client_id}" + (f" ({self.account.name})" if self.account else "")
        self.replay = False
        self.closed = False                     # the browser left
        self._shown: dict[Any, Any] = {}        # last value sent to each widget (send only changes)
        self.role: Role | None = None
        self._warned_epoch = -1
        self._armed_at, self._said_seq = -float("inf"), None     # this page's last Arm, the refusal said
        self.notes = LeaseNote()                # the operator's message, tied to the lease it speaks of
        self.phone = is_phone(client)
        params = getattr(link, "params", None)
        self.scene = ClientScene(client, params) if params is not None else None
        keys_not_camera(client)                 # every page: the camera moves with mouse, touch, presets
        self._add_bar(link, sign_out)
        self._add_view_recording_replay(link)
        self.tuning = TuningPanel(client, link, pool)
        self.calibration: CalibrationPanel | None = None      # made for who flies
        self.files = RecordingsPanel(client, link, pool, self.account) if not replay else None
        self.own = OwnNames(link, pool, self.account)
        self.ta = TAPanel(client, link, pool) if self.account is not None and self.account.staff and not replay \
            else None
        self.stick: PilotStick | None = None
        self.set_camera(DEFAULT_PRESET)
        if replay:
            self.become_replay()
        self.apply_role(link.role)

    def _add_bar(self, link: ClientLink, sign_out: Callable[[], None] | None) -> None:
        """The status bar: a floating window pinned top left on a desktop; on a phone, the top of the
        bottom sheet (the toolkit shows extra windows at the sheet's end)."""
        gui = self.client.gui
        self.bar = gui.add_folder("Status", order=-100) if self.phone else gui.add_panel(order=-100)
        tab = self.bar if self.phone else self.bar.add_tab("Status")
        with tab:
            self.status = gui.add_html("")
            self.video = VideoPanel(self.client, getattr(link, "rig_link", link), phone=self.phone)  # one watch a rig
            self.lease = gui.add_html("", visible=self.account is not None)
            self.queue = gui.add_button("Join queue", visible=False, hint="wait for the rig: you fly when it is your turn")
            self.queue.on_click(lambda _: self.pool.submit(self._queue))
            self.note = gui.add_markdown("")
            if sign_out is not None:
                out = gui.add_button("Sign out", color="gray")
                out.on_click(lambda _: self.pool.submit(sign_out))
        if not self.phone:
            self.bar.float(x=12, y=12, width=360)
        actions = {"arm": lambda: self._arm(link), "kill": lambda: link.kill(self.who),
                   "manoeuvre": link.manoeuvre, "release": lambda: self.pool.submit(self._release),
                   "record": link.record}        # the Operator folder: between the queue and the note
        self.motors = MotorControls(self.client, tab, (self.queue.order + self.note.order) / 2, actions,
                                    account=self.account is not None)

    def _add_view_recording_replay(self, link: ClientLink) -> None:
        """The camera presets, the plots, the recorder and the replay timeline (shown on a replay)."""
        gui = self.client.gui
        with gui.add_folder("View", order=-5):
            cams = gui.add_button_group("Camera", options=tuple(CAMERA_PRESETS))
            cams.on_click(lambda ev: self.set_camera(ev.target.value))
        self.plots = PlotPanel(gui)
        self.replay_folder = gui.add_folder("Replay", order=-4, visible=False)
        with self.replay_folder:
            play = gui.add_button_group("Playback", options=("Play", "Pause"))
            play.on_click(lambda ev: link.replay_cmd(pause=ev.target.value == "Pause"))
            self.timeline = gui.add_slider("Time [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.timeline.on_update(lambda ev: self._seek(ev))
            self.speed = gui.add_dropdown("Speed", options=("0.1", "0.25", "0.5", "1", "2", "5", "10"),
                                          initial_value="1")
            self.speed.on_update(lambda ev: None if ev.client is None else link.replay_cmd(speed=float(self.speed.value)))
            self.recorded = gui.add_markdown("")

    # --- roles ----------------------------------------------------------------------------
    def apply_role(self, role: Role) -> None:
        """Give the page what ``role`` uses, and nothing more: motor controls, the recorder, the
        design buttons, the calibration wizard and the stick only to who flies (KILL to a TA too)."""
        if role == self.role or self.replay:
            return
        self.role = role
        flies = role.flies
        with self.client.atomic():
            self.queue.visible = self.account is not None and not flies
            self.motors.follow(role)
            self.tuning.allow_design(flies)
        self._calibration(flies)                  # the operator's (or a TA's holding the lease)
        if flies and self.stick is None:
            self.stick = PilotStick(self.client, lambda: self.link.kill(self.who))
            self.stick.place()
        elif not flies and self.stick is not None:
            stick, self.stick = self.stick, None
            stick.remove()
            stick.place = lambda: None                   # type: ignore[method-assign]  # its camera callback
        log.info("%s is %s%s", self.who, role.name, " (TA)" if role.ta else "")

    def _calibration(self, flies: bool) -> None:
        if flies and self.calibration is None and not self.link.is_replay:
            self.calibration = CalibrationPanel(self.client, self.link, self.pool)
        elif not flies and self.calibration is not None:
            panel, self.calibration = self.calibration, None
            panel.remove()

    def _queue(self) -> None:
        """Join the queue, or leave it (pool thread)."""
        if self.account is None or self.link.role.flies:
            return
        queued = self.account.name in self.link.lease.get("queue", [])
        reply = self.link.ask("leave") if queued else self.link.ask("join", present=True)   # this page is open
        err = reply.get("error") or {}
        self.notes.say("" if reply.get("ok") else f"refused: {str(err.get('message', ''))[:200]}",
                       reply.get("lease") or self.link.lease)

    def _arm(self, link: ClientLink) -> None:
        self._armed_at = time.monotonic()
        link.arm(self.who)

    def _say_refused_arm(self) -> None:
        """The rig refused this page's Arm (``no_lease``: it had not heard the lease yet): say so."""
        ev = self.link.event
        if time.monotonic() - self._armed_at > ARM_REFUSAL_S or not isinstance(ev, dict) \
                or ev.get("event") != "rejected" or ev.get("command") != "arm" or ev.get("seq") == self._said_seq:
            return
        self._said_seq = ev.get("seq")
        why = str(ev.get("error", ""))[:160] if ev.get("code") != "no_lease" else \
            "the rig had not heard your lease yet: press Arm again"
        self.notes.say(f"Arm refused by the rig: {why}", self.link.lease)

    def _release(self) -> None:
        if self.account is not None and self.link.role.name == "operator":
            reply = self.link.ask("leave")
            if reply.get("ok"):
                self.notes.say("released: the rig lands and goes to the next in the queue", reply.get("lease"))

    @property
    def held(self) -> bool:
        return self.stick is not None and self.stick.wants_hold

    def _seek(self, ev: viser.GuiEvent) -> None:
        if ev.client is not None:           # a person moved it, not the refresh
            self.link.replay_cmd(seek=float(self.timeline.value))

    def become_replay(self) -> None:
        """The rig turned out to be a replay: remove every motor control, the stick, the TA panel
        and the recorder's files."""
        if self.replay:
            return
        self.replay = True
        self.queue.remove()
        self.motors.remove()
        if self.stick is not None:
            self.stick.remove()
            self.stick = None
        if self.files is not None:                 # a replay has no recorder and no lease to act on
            self.files.folder.remove()
        if self.ta is not None:
            self.ta.remove()
        self.files = self.ta = None
        self.replay_folder.visible = True
        self.tuning.become_replay()
        self._calibration(False)

    def _set(self, key: Any, handle: Any, attr: str, value: Any) -> None:
        if self._shown.get(key) != value:
            self._shown[key] = value
            setattr(handle, attr, value)

    def refresh(self, status_html: str) -> None:
        """Follow the bus: status bar, KILL colour, replay timeline, recorder (a few times a second)."""
        rp, rs = self.link.replay, self.link.recorder
        self._set("status", self.status, "content", status_html)
        if rp and not self.replay:
            self.become_replay()
        if self.replay:
            if rp:
                try:
                    dur, t = max(float(rp["duration"]), 0.01), float(rp["t"])
                except (KeyError, TypeError, ValueError):
                    return
                self._set("tmax", self.timeline, "max", round(dur, 2))
                self._set("t", self.timeline, "value", round(min(max(t, 0.0), dur), 2))
                cfg = self.tuning.active
                self._set("rec", self.recorded, "content",
                          f"**recorded** `{rp.get('file', '')}`: {cfg.get('mode', '?')} + "
                          f"{cfg.get('estimator', '?')}, {dur:.1f} s")
            return
        self.apply_role(self.link.role)
        self._say_refused_arm()
        self._set("note", self.note, "content", self.notes.text(self.link.lease))    # gone once the lease moves on
        if self.account is not None:
            lease = self.link.lease
            text = lease_text(lease, self.account)
            self._set("lease", self.lease, "content", f'<div class="helilab-lease" style="font:12px sans-serif">'
                      f"{text}</div>")
            queued = self.account.name in lease.get("queue", [])
            self._set("queue", self.queue, "label", "Leave queue" if queued else "Join queue")
            if self.ta is not None:
                self._set("talease", self.ta.lease, "content", self.ta.show_lease(lease, text))
                self._set("tanote", self.ta.message, "content", self.ta.note(lease))
            if warning(lease, self.account) and self._warned_epoch != lease.get("epoch"):
                self._warned_epoch = lease.get("epoch", -1)
                self.client.add_notification("2 minutes left", "your lease ends soon: land the rig",
                                             color="yellow", auto_close_seconds=15.0)
        armed = bool(self.link.status.get("armed")) and self.link.connected
        self.motors.show(armed, lambda: self._recorder_text(rs))

    def _recorder_text(self, rs: dict[str, Any]) -> str:
        """The Recording folder's text: the recorder's state and the sessions this user may see
        (asked only where the page has the folder: a page that may record)."""
        if not rs:
            return "no recorder on the bus (start one with `helilab record --service`)"
        listed = rs.get("sessions")
        sessions = [n for n in listed if isinstance(n, str)][-20:] if isinstance(listed, list) else []
        file = str(rs.get("file") or "") if rs.get("recording") else ""
        names = self.own.visible(sessions + ([file] if file and file not in sessions else []))
        state = (f"recording {f'`{file}` ' if file in names else ''}({rs.get('messages')} messages)" if file
                 else "not recording")
        listing = "<br>".join([n for n in names if n in sessions][-8:]) or "no sessions yet"
        return f"{state}<br>**sessions**<br>{listing}"

    def set_camera(self, name: str) -> None:
        pos, look = camera_view(name, self.phone)
        with self.client.atomic():
            self.client.camera.up_direction = (0.0, 0.0, 1.0)
            self.client.camera.position = pos
            self.client.camera.look_at = look

    def follow(self, change: dict[str, Any]) -> None:
        """Another console (or this one) applied a configuration: show it (``config/changed``)."""
        self.tuning.follow(change)

    def close(self) -> None:
        """Take everything of this browser down (sign-out): controls, stick, scene."""
        self.closed = True
        if self.stick is not None:
            stick, self.stick = self.stick, None
            stick.remove()
            stick.place = lambda: None                   # type: ignore[method-assign]
        self.client.gui.reset()
        if self.scene is not None:
            self.scene.remove()
