"""The tuning panel: controller and estimator, Q and R, PD gains, observer poles, the design.

Every design is computed by the backend: edits change the draft, a preview query shows what
it would give (gains, pole map, predicted step response), Apply sends it.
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

MODE_LABELS = {"feedforward": "Feed-forward (Part 1)", "pd": "PD + P (Part 2)", "lqr": "LQR (Part 3)",
               "lqr_i": "LQR + I (Part 3)"}
EST_LABELS = {"derivative": "filtered derivative", "full": "observer y = (p, e, λ)",
              "elev_travel": "observer y = (e, λ)", "kalman": "Kalman", "custom": "observer, custom y"}


def _fmt(M: Any) -> str:
    rows = np.atleast_2d(np.asarray(M, dtype=float))
    tiny = 1e-9 * max(1.0, float(np.abs(rows).max()))
    rows = np.where(np.abs(rows) < tiny, 0.0, rows)    # numerical zeros shown as 0
    return "<br>".join("[" + ", ".join(f"{v:.4g}" for v in r) + "]" for r in rows)


class TuningPanel:
    """One browser's tuning folder; ``draft`` is the configuration being edited, not yet applied."""

    def __init__(self, client: viser.ClientHandle, link: RigLink, pool: ThreadPoolExecutor) -> None:
        self.client, self.link, self.pool = client, link, pool
        self.active: dict[str, Any] = {}
        self.draft: dict[str, Any] = {}
        self.report: dict[str, Any] = {}    # the report's configuration, from the service
        self.version = -1                   # configuration version the panel shows
        self._preview_lock = threading.Lock()
        self._preview_pending = False
        self._loading = True           # widget updates while loading are not edits
        self._build_tuning(client.gui)
        self.load_active()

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
            buttons = self.design_buttons = gui.add_button_group("Design", options=("Apply", "Revert", "Reset to report"))
            buttons.on_click(lambda ev: self.pool.submit(self._button, ev.target.value))
            self.message = gui.add_markdown("")
            self.gains = gui.add_markdown("")
            self.polemap = gui.add_html(pole_map_svg([]))
            z = np.zeros(2)
            self.predicted = gui.add_uplot(data=(z, z, z), series=(up.Series(label="t [s]"),
                                           up.Series(label="a", stroke="#1f77b4"), up.Series(label="b", stroke="#d62728")),
                                           title="Predicted unit-step response (linear)", aspect=2.0,
                                           scales={"x": up.Scale(time=False, auto=True)}, legend=up.Legend(show=True))

    def become_replay(self) -> None:
        """A replay rig takes no configuration: the panel shows the recorded one, no Apply."""
        self.design_buttons.remove()
        self.message.content = "replay: the recorded configuration (a replay takes no changes)"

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

