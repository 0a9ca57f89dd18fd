"""Each browser's own controls: Arm/Kill, camera presets, the tuning panel, the joystick.

Built per client (viser client handles), so operators and spectators can get different
controls. Callbacks stay short: they change the draft configuration, queue a preview, send
a command or set a scene property; every design is computed by the backend.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import viser
import viser.uplot as up

from app.link import RigLink
from app.polemap import pole_map_svg
from app.scene import CAMERA_PRESETS

JOY_CENTRE = (0.95, 0.7, 0.03)     # m: the pad on the table, front right from the front camera
JOY_TRAVEL = 0.2                   # m of knob travel for full deflection
MODE_LABELS = {"feedforward": "Feed-forward (Part 1)", "pd": "PD + P (Part 2)", "lqr": "LQR (Part 3)",
               "lqr_i": "LQR + I (Part 3)"}
EST_LABELS = {"derivative": "filtered derivative", "full": "observer y = (p, e, λ)",
              "elev_travel": "observer y = (e, λ)", "kalman": "Kalman", "custom": "observer, custom y"}


def _fmt(M: Any) -> str:
    rows = np.atleast_2d(np.asarray(M, dtype=float))
    tiny = 1e-9 * max(1.0, float(np.abs(rows).max()))
    rows = np.where(np.abs(rows) < tiny, 0.0, rows)    # numerical zeros shown as 0
    return "<br>".join("[" + ", ".join(f"{v:.4g}" for v in r) + "]" for r in rows)


class ClientConsole:
    """One browser's panel; ``draft`` is the configuration being edited, not yet applied."""

    def __init__(self, client: viser.ClientHandle, link: RigLink, pool: ThreadPoolExecutor) -> None:
        self.client, self.link, self.pool = client, link, pool
        self.active: dict[str, Any] = {}
        self.draft: dict[str, Any] = {}
        self.report: dict[str, Any] = {}    # the report's configuration, from the service
        self.version = -1                   # configuration version the panel shows
        self.joy = (0.0, 0.0)
        self.held = False
        self._preview_lock = threading.Lock()
        self._preview_pending = False
        self._loading = True           # widget updates while loading are not edits
        gui = client.gui
        with gui.add_folder("Operator", order=-5):
            row = self.motors = gui.add_button_group("Motors", options=("Arm", "Kill"))
            row.on_click(lambda ev: link.arm() if ev.target.value == "Arm" else link.kill())
            self.kill = gui.add_button("KILL", color="red", hint="Motors off, latched until Arm")
            self.kill.on_click(lambda _: link.kill())
            cams = gui.add_button_group("Camera", options=tuple(CAMERA_PRESETS))
            cams.on_click(lambda ev: self.set_camera(ev.target.value))
        with gui.add_folder("Recording", order=5, expand_by_default=False):
            rec = gui.add_button_group("Session", options=("Record", "Stop"))
            rec.on_click(lambda ev: link.record(ev.target.value == "Record"))
            self.rec_md = gui.add_markdown("")
        self.replay_folder = gui.add_folder("Replay", order=-4, visible=False)
        with self.replay_folder:
            play = gui.add_button_group("Playback", options=("Play", "Pause"))
            play.on_click(lambda ev: link.replay_cmd(pause=ev.target.value == "Pause"))
            self.timeline = gui.add_slider("Time [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.timeline.on_update(lambda _: None if self._loading else link.replay_cmd(seek=self.timeline.value))
            self.speed = gui.add_dropdown("Speed", options=("0.1", "0.25", "0.5", "1", "2", "5", "10"),
                                          initial_value="1")
            self.speed.on_update(lambda _: None if self._loading else link.replay_cmd(speed=float(self.speed.value)))
        self._build_tuning(gui)
        self._build_joystick(client.scene)
        self.load_active()
        self.set_camera("Three-quarter")

    def refresh(self) -> None:
        """Follow the replay's timeline and the recorder's state (called a few times a second)."""
        rp, rs = self.link.replay, self.link.recorder
        self._loading = True
        try:
            if rp:
                self.replay_folder.visible = True
                self.motors.disabled = self.kill.disabled = True     # a replay takes no commands
                self.timeline.max = max(float(rp["duration"]), 0.01)
                self.timeline.value = min(float(rp["t"]), self.timeline.max)
            if rs:
                state = f"🔴 recording `{rs['file']}` ({rs['messages']} messages)" if rs["recording"] else "not recording"
                listing = "<br>".join(rs.get("sessions", [])[-8:]) or "no sessions yet"
                self.rec_md.content = f"{state}<br>**sessions**<br>{listing}"
            elif not rp:
                self.rec_md.content = "no recorder on the bus (start one with `helilab record --service`)"
        finally:
            self._loading = False

    # --- camera and joystick -----------------------------------------------------------
    def set_camera(self, name: str) -> None:
        pos, look = CAMERA_PRESETS[name]
        self.client.camera.position = pos
        self.client.camera.look_at = look

    def _build_joystick(self, scene: viser.SceneApi) -> None:
        x0, y0, z0 = JOY_CENTRE
        scene.add_box("/joystick/pad", color=(60, 60, 70), dimensions=(2 * JOY_TRAVEL + 0.05,) * 2 + (0.01,),
                      position=(x0, y0, z0 - 0.01))
        scene.add_label("/joystick/label", "joystick: drag the knob", position=(x0 + JOY_TRAVEL + 0.05, y0, z0))
        L = JOY_TRAVEL
        self.knob = scene.add_transform_controls(
            "/joystick/knob", scale=0.4, active_axes=(True, True, False), disable_rotations=True,
            translation_limits=((x0 - L, x0 + L), (y0 - L, y0 + L), (z0, z0)), position=JOY_CENTRE)
        self.knob.on_drag_start(lambda _: setattr(self, "held", True))
        self.knob.on_update(lambda _: self._on_knob())
        self.knob.on_drag_end(lambda _: self._release())

    def _on_knob(self) -> None:
        x0, y0, _ = JOY_CENTRE
        px, py, _ = self.knob.position
        # screen right from the front camera is +y; away from the camera (-x) is "forward" (y < 0)
        self.joy = (float(np.clip((py - y0) / JOY_TRAVEL, -1, 1)), float(np.clip((px - x0) / JOY_TRAVEL, -1, 1)))
        self.held = True

    def _release(self) -> None:
        self.held = False
        self.joy = (0.0, 0.0)
        self.knob.position = JOY_CENTRE            # spring return
        self.link.joystick(0.0, 0.0, False)

    # --- tuning panel --------------------------------------------------------------------
    def _slider(self, label: str, path: tuple[str, ...], lo: float, hi: float, step: float, log: bool = False):
        h = self.client.gui.add_slider(label + (" (log10)" if log else ""), min=lo, max=hi, step=step,
                                       initial_value=lo)
        h.on_update(lambda _: self._edit(path, 10 ** h.value if log else h.value))
        self._sliders.append((h, path, log))
        return h

    def _build_tuning(self, gui: viser.GuiApi) -> None:
        self._sliders: list = []
        with gui.add_folder("Tuning", order=10):
            self.mode = gui.add_dropdown("Controller", options=tuple(MODE_LABELS.values()))
            self.mode.on_update(lambda _: self._edit(("mode",), _key(MODE_LABELS, self.mode.value)))
            self.est = gui.add_dropdown("Estimator", options=tuple(EST_LABELS.values()))
            self.est.on_update(lambda _: self._edit(("estimator",), _key(EST_LABELS, self.est.value)))
            with gui.add_folder("LQR Q, R (Part 3 P2)", expand_by_default=False):
                for i, n in enumerate(("p", "pdot", "edot")):
                    self._slider(f"Q {n}", ("lqr", "q", i), -2, 4, 0.05, log=True)
                for i, n in enumerate(("Vs", "Vd")):
                    self._slider(f"R {n}", ("lqr", "r", i), -3, 3, 0.05, log=True)
            with gui.add_folder("LQR + I Q, R (Part 3 P3)", expand_by_default=False):
                for i, n in enumerate(("p", "pdot", "edot", "gamma", "zeta")):
                    self._slider(f"Q {n}", ("lqr_i", "q", i), -2, 4, 0.05, log=True)
                for i, n in enumerate(("Vs", "Vd")):
                    self._slider(f"R {n}", ("lqr_i", "r", i), -3, 3, 0.05, log=True)
            with gui.add_folder("PD + P (Part 2)", expand_by_default=False):
                self._slider("K_pp", ("pd", "kpp"), 0.0, 20.0, 0.05)
                self._slider("K_pd", ("pd", "kpd"), 0.0, 15.0, 0.05)
                self._slider("K_rp", ("pd", "krp"), -5.0, 0.0, 0.05)
                self._slider("elevation K_p", ("pd", "kep"), 0.0, 100.0, 0.5)
                self._slider("elevation K_i", ("pd", "kei"), 0.0, 50.0, 0.5)
                self._slider("elevation K_d", ("pd", "ked"), 0.0, 100.0, 0.5)
            with gui.add_folder("Observer poles (Part 4)", expand_by_default=False):
                self._slider("rule scale", ("observer", "scale"), 1.0, 50.0, 0.5)
                self._slider("rule spacing", ("observer", "spacing"), 0.01, 0.5, 0.01)
                self.poles_full = gui.add_text("poles y=(p,e,λ)", initial_value="", hint="comma-separated; empty: rule")
                self.poles_full.on_update(lambda _: self._edit_poles("poles_full", self.poles_full.value))
                self.poles_et = gui.add_text("poles y=(e,λ)", initial_value="", hint="comma-separated; empty: rule")
                self.poles_et.on_update(lambda _: self._edit_poles("poles_elev_travel", self.poles_et.value))
            buttons = gui.add_button_group("Design", options=("Apply", "Revert", "Reset to report"))
            buttons.on_click(lambda ev: self.pool.submit(self._button, ev.target.value))
            self.message = gui.add_markdown("")
            self.gains = gui.add_markdown("")
            self.polemap = gui.add_html(pole_map_svg([]))
            z = np.zeros(2)
            self.predicted = gui.add_uplot(data=(z, z, z), series=(up.Series(label="t [s]"),
                                           up.Series(label="a", stroke="#1f77b4"), up.Series(label="b", stroke="#d62728")),
                                           title="Predicted unit-step response (linear)", aspect=2.0,
                                           scales={"x": up.Scale(time=False, auto=True)}, legend=up.Legend(show=True))

    def _edit(self, path: tuple, value: Any) -> None:
        if self._loading or not self.draft:
            return
        node = self.draft
        for key in path[:-2] if isinstance(path[-1], int) else path[:-1]:
            node = node.setdefault(key, {})
        if isinstance(path[-1], int):
            node[path[-2]][path[-1]] = float(value)
        else:
            node[path[-1]] = value
        self.request_preview()

    def _edit_poles(self, key: str, text: str) -> None:
        try:
            poles = [float(s) for s in text.replace(";", ",").split(",") if s.strip()]
        except ValueError:
            self.message.content = f"❌ poles must be numbers separated by commas, got `{text}`"
            return
        self._edit(("observer", key), poles)

    def load_active(self, reply: dict[str, Any] | None = None) -> None:
        """Show the backend's active configuration in the widgets and the draft.

        ``reply`` is a set reply or a ``config/changed`` message (both carry the configuration
        and its design); without one, the configuration is asked of the service.
        """
        reply = reply if reply is not None else self.link.get_config()
        if not reply.get("ok", True) or "config" not in reply:
            self.message.content = f"❌ {reply.get('error', {}).get('message', 'no configuration')}"
            return
        self._loading = True
        self.version = int(reply.get("version", self.version))
        self.report = reply.get("report", self.report)
        self.active = reply["config"]
        self.mode.value = MODE_LABELS[self.active["mode"]]
        self.est.value = EST_LABELS[self.active["estimator"]]
        for h, path, log in self._sliders:
            v = _get(self.active, path)
            h.value = float(np.clip(math.log10(v) if log else v, h.min, h.max))
        self.poles_full.value = ", ".join(f"{p:g}" for p in self.active["observer"]["poles_full"])
        self.poles_et.value = ", ".join(f"{p:g}" for p in self.active["observer"]["poles_elev_travel"])
        self.draft = _copy(self.active)
        self.draft.pop("rate_hz", None)
        self._loading = False
        if "design" in reply:
            self.show_design(reply)

    def follow(self, change: dict[str, Any]) -> None:
        """Another console (or this one) applied a configuration: show it (``config/changed``)."""
        if int(change.get("version", -1)) > self.version:
            self.load_active(change)

    def request_preview(self) -> None:
        with self._preview_lock:
            if self._preview_pending:
                return                 # the running preview will pick up the latest draft
            self._preview_pending = True
        self.pool.submit(self._preview)

    def _preview(self) -> None:
        with self._preview_lock:
            self._preview_pending = False
        reply = self.link.preview(self.draft)
        if reply.get("ok"):
            self.show_design(reply, previewing=True)
        else:
            err = reply["error"]
            self.message.content = f"❌ **{err['field'] or err['code']}**: {err['message']} (nothing changed)"

    def _button(self, which: str) -> None:
        if which == "Revert":
            self.load_active()
            self.message.content = "↩ draft discarded: showing the active design"
            return
        patch = self.draft
        if which == "Reset to report":
            patch = _copy(self.report)
            patch.pop("rate_hz", None)
        reply = self.link.set_config(patch)
        if reply.get("ok"):
            self.load_active(reply)
            self.message.content = f"✅ applied at tick {reply.get('applied_seq')}"
        else:
            err = reply["error"]
            self.message.content = f"❌ **{err['field'] or err['code']}**: {err['message']} — the loop keeps its gains"

    def show_design(self, reply: dict[str, Any], previewing: bool = False) -> None:
        d = reply["design"]
        mode = d["mode"]
        fb = d.get(mode) if mode in ("lqr", "lqr_i") else None
        parts = [f"**{'preview' if previewing else 'active'}**: {MODE_LABELS[mode]} + {EST_LABELS[d['estimator']]}"]
        if fb:
            parts.append(f"K =<br><code>{_fmt(fb['K'])}</code><br>P =<br><code>{_fmt(fb['P'])}</code>")
        ob = d["observer"]
        parts.append(f"L ({ob['name']}) =<br><code>{_fmt(ob['L'])}</code>")
        self.gains.content = "<br>".join(parts)
        self.polemap.content = pole_map_svg([("closed loop", "#1f77b4", d["closed_loop"]["poles"]),
                                             (f"observer ({ob['name']})", "#ff7f0e", ob["poles"])])
        step = reply.get("step")
        if step and step["inputs"]:
            y = np.array(step["y"])
            t = np.array(step["t"])
            # the diagonal responses: each tracked output to its own reference
            pairs = [(0, 0), (1, 1)] if mode != "pd" else [(0, 1), (1, 2)]
            self.predicted.data = (t, y[pairs[0]], y[pairs[1]])
            if previewing:
                self.message.content = "preview: press **Apply** to fly it"


def _key(labels: dict[str, str], label: str) -> str:
    return next(k for k, v in labels.items() if v == label)


def _get(cfg: dict, path: tuple) -> float:
    node: Any = cfg
    for k in path:
        node = node[k]
    return float(node)


def _copy(cfg: dict) -> dict:
    return {k: _copy(v) if isinstance(v, dict) else (list(v) if isinstance(v, (list, tuple)) else v)
            for k, v in cfg.items()}

