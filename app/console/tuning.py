"""The tuning panel: controller and estimator, Q and R, PD gains, observer poles, the design.

Every design is computed by the backend: edits change the draft, a preview query shows what
it would give (gains, pole map, predicted step response), Apply sends it.
"""

from __future__ import annotations

import html
import math
import re
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import viser
import viser.uplot as up

from app.console.link import RigLink
from app.console.polemap import pole_map_svg
from backend.control.modes import MODE, MODES


def mode_labels() -> dict[str, str]:
    """The controller selector's choices, mode name -> label, in :mod:`backend.control.modes`' order."""
    return {m.name: m.label for m in MODES}


EST_LABELS = {"derivative": "filtered derivative", "full": "observer y = (p, e, λ)",
              "elev_travel": "observer y = (e, λ)", "kalman": "Kalman", "custom": "observer, custom y"}


# the beginning of a non-negative number still being typed ("", ".", "1e", "2.5e-")
PARTIAL = re.compile(r"\+?(\d*\.?\d*([eE][+-]?\d*)?)?")
INPUTS = ("Vs", "Vd")
INPUT_LABELS = ("Ṽs", "Ṽd")
FULL_STATES = ("p", "ṗ", "e", "ė", "λ", "λ̇")
OUT_LABELS = {"p": "p", "e": "e", "lam": "λ"}
PRETTY = {"p": "p", "e": "e", "edot": "ė", "lam": "λ", "lamdot": "λ̇", "p_c": "p_c", "edot_c": "ė_c",
          "e_c": "e_c", "lamdot_c": "λ̇_c"}
FIELD_LABELS = {"lqr.q": "Q of LQR (Part 3 P2)", "lqr.r": "R of LQR (Part 3 P2)", "lqr_i.q": "Q of LQR + I",
                "lqr_i.r": "R of LQR + I", "observer.custom_outputs": "custom y (observer checkboxes)",
                "observer.poles_full": "poles y=(p,e,λ)", "observer.poles_elev_travel": "poles y=(e,λ)"}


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
        self._note = ""                # what the draft is, said before the preview's message
        self._loading = True           # widget updates while loading are not edits
        self.replay = False            # a replay rig: no Design buttons, ever
        self._build_tuning(client.gui)
        self.load_active()

    # --- tuning panel --------------------------------------------------------------------
    def _slider(self, label: str, path: tuple[str, ...], lo: float, hi: float, step: float):
        h = self.client.gui.add_slider(label, min=lo, max=hi, step=step, initial_value=lo)
        h.on_update(lambda _: self._edit(path, h.value))
        self._sliders.append((h, path, False))
        return h

    def _weight(self, label: str, path: tuple[str, ...], lo: float, hi: float, positive: bool) -> None:
        """A weight as a text box (its linear value, typed freely) with a log10 slider beside it."""
        gui = self.client.gui
        box = gui.add_text(label, initial_value="1", hint=f"{label}: any number "
                           + ("> 0 (R must be positive definite)" if positive else ">= 0 (Q must be PSD)"))
        sl = gui.add_slider(f"{label} log10", min=lo, max=hi, step=0.05, initial_value=0.0)
        name = f"{label} of {MODE[path[0]].label.split(' (')[0]}"

        def typed(ev: viser.GuiEvent) -> None:
            if ev.client is None or self._loading:
                return
            value, problem, final = read_weight(box.value, positive)
            if problem:
                keeps = f"{_get(self.draft, path):g}" if self.draft else "its value"
                if final:                        # no more typing can make it a weight: put the draft back
                    self._invalid.pop(path, None)
                    self._loading = True
                    box.value = keeps
                    self._loading = False
                    self.message.content = f"**{name}**: {problem} (nothing changed: the draft keeps {keeps})"
                else:                            # unfinished: wait for more, and Apply waits too
                    self._invalid[path] = f"**{name}**: {problem}"
                    self.message.content = f"{self._invalid[path]}; the draft keeps {keeps}, Apply waits for it"
                return
            self._invalid.pop(path, None)
            self._loading = True
            sl.value = float(np.clip(math.log10(value), lo, hi)) if value > 0 else lo
            self._loading = False
            self._edit(path, value)

        def slid(ev: viser.GuiEvent) -> None:
            if ev.client is None or self._loading:
                return
            v = float(f"{10 ** sl.value:.4g}")
            self._invalid.pop(path, None)
            self._loading = True
            box.value = f"{v:g}"
            self._loading = False
            self._edit(path, v)

        box.on_update(typed)
        sl.on_update(slid)
        self._weights.append((box, sl, path))

    def _build_tuning(self, gui: viser.GuiApi) -> None:
        self._sliders: list = []
        self._weights: list = []
        self._invalid: dict[tuple, str] = {}    # boxes holding an unfinished entry: Apply waits
        tuning = gui.add_folder("Tuning", order=10)
        with tuning:
            labels = mode_labels()
            self.mode = gui.add_dropdown("Controller", options=tuple(labels.values()))
            self.mode.on_update(lambda _: self._edit(("mode",), _key(labels, self.mode.value)))
            self.est = gui.add_dropdown("Estimator", options=tuple(EST_LABELS.values()))
            self.est.on_update(lambda _: self._edit(("estimator",), _key(EST_LABELS, self.est.value)))
            with gui.add_folder("LQR Q, R (Part 3 P2)", expand_by_default=False):
                for i, n in enumerate(MODE["lqr"].states):
                    self._weight(f"Q {n}", ("lqr", "q", i), -2, 4, positive=False)
                for i, n in enumerate(INPUTS):
                    self._weight(f"R {n}", ("lqr", "r", i), -3, 3, positive=True)
            with gui.add_folder("LQR + I Q, R (Part 3 P3)", expand_by_default=False):
                for i, n in enumerate(MODE["lqr_i"].states):
                    self._weight(f"Q {n}", ("lqr_i", "q", i), -2, 4, positive=False)
                for i, n in enumerate(INPUTS):
                    self._weight(f"R {n}", ("lqr_i", "r", i), -3, 3, positive=True)
            with gui.add_folder("PD + P (Part 2)", expand_by_default=False):
                self._slider("K_pp", ("pd", "kpp"), 0.0, 20.0, 0.05)
                self._slider("K_pd", ("pd", "kpd"), 0.0, 15.0, 0.05)
                self._slider("K_rp", ("pd", "krp"), -5.0, 0.0, 0.05)
                self._slider("elevation K_p", ("pd", "kep"), 0.0, 100.0, 0.5)
                self._slider("elevation K_i", ("pd", "kei"), 0.0, 50.0, 0.5)
                self._slider("elevation K_d", ("pd", "ked"), 0.0, 100.0, 0.5)
            with gui.add_folder("Observer (Part 4)", expand_by_default=False):
                self.custom = {}
                for name, label in (("p", "custom y has p"), ("e", "custom y has e"), ("lam", "custom y has λ")):
                    cb = self.custom[name] = gui.add_checkbox(label, initial_value=True,
                                                              hint="outputs of the 'observer, custom y' estimator")
                    cb.on_update(lambda ev: None if ev.client is None else self._edit(
                        ("observer", "custom_outputs"), [n for n, c in self.custom.items() if c.value]))
                self._slider("rule scale", ("observer", "scale"), 1.0, 50.0, 0.5)
                self._slider("rule spacing", ("observer", "spacing"), 0.01, 0.5, 0.01)
                self.poles_full = gui.add_text("poles y=(p,e,λ)", initial_value="", hint="comma-separated; empty: rule")
                self.poles_full.on_update(lambda _: self._edit_poles("poles_full", self.poles_full.value))
                self.poles_et = gui.add_text("poles y=(e,λ)", initial_value="", hint="comma-separated; empty: rule")
                self.poles_et.on_update(lambda _: self._edit_poles("poles_elev_travel", self.poles_et.value))
            self._design_at = (tuning, self.poles_et.order + 0.5)    # the Design buttons: made for who flies
            self.design_buttons: Any = None
            self.message = gui.add_markdown("")
            self.gains = gui.add_markdown("")
            self.polemap = gui.add_html(pole_map_svg([]))
            z = np.zeros(2)
            self._step_names: tuple[str, ...] = ()
            self._active_step: tuple = ()
            self.predicted = gui.add_uplot(data=(z, z, z), series=self._step_series(("draft a", "draft b")),
                                           title="Predicted unit-step response (linear)", aspect=2.0,
                                           scales={"x": up.Scale(time=False, auto=True)}, legend=up.Legend(show=True))

    def allow_design(self, allowed: bool) -> None:
        """Make the Design buttons (Apply, Revert, Reset to report) for who flies; remove them
        for anyone else (a page is sent no control its role cannot use)."""
        if allowed and self.design_buttons is None and not self.replay:
            container, order = self._design_at
            with container:
                buttons = self.design_buttons = self.client.gui.add_button_group(
                    "Design", options=("Apply", "Revert", "Reset to report"), order=order)
            buttons.on_click(lambda ev: self.pool.submit(self._button, ev.target.value))
        elif not allowed and self.design_buttons is not None:
            buttons, self.design_buttons = self.design_buttons, None
            buttons.remove()

    def become_replay(self) -> None:
        """A replay rig takes no configuration: the panel shows the recorded one, no Apply."""
        self.replay = True
        self.allow_design(False)
        self.message.content = "replay: the recorded configuration (a replay takes no changes)"

    def _edit(self, path: tuple, value: Any) -> None:
        if self._loading or not self.draft:
            return
        self._note = ""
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
            self.message.content = f"**{key}**: poles must be numbers separated by commas, got `{html.escape(text)}`"
            return
        self._edit(("observer", key), poles)

    def load_active(self, reply: dict[str, Any] | None = None) -> None:
        """Show the backend's active configuration in the widgets and the draft.

        ``reply`` is a set reply or a ``config/changed`` message (both carry the configuration
        and its design); without one, the configuration is asked of the service.
        """
        reply = reply if reply is not None else self.link.get_config()
        if not reply.get("ok", True) or "config" not in reply:
            self.message.content = error_text(reply.get("error", {}), "no configuration shown")
            return
        with self.client.atomic():
            self._load(reply)

    def _load(self, reply: dict[str, Any]) -> None:
        self._loading = True
        self.version = int(reply.get("version", self.version))
        self.report = reply.get("report", self.report)
        self.active = reply["config"]
        self.draft = _copy(self.active)
        self.draft.pop("rate_hz", None)
        self._show_draft(self.active)
        if "design" in reply:
            self.show_design(reply)

    def _show_draft(self, cfg: dict[str, Any]) -> None:
        """Put a configuration into every widget (not an edit)."""
        self._loading = True
        self.mode.value = MODE[cfg["mode"]].label
        self.est.value = EST_LABELS[cfg["estimator"]]
        for h, path, _ in self._sliders:
            h.value = float(np.clip(_get(cfg, path), h.min, h.max))
        self._invalid.clear()
        for box, sl, path in self._weights:
            v = _get(cfg, path)
            box.value = f"{v:g}"
            sl.value = float(np.clip(math.log10(v), sl.min, sl.max)) if v > 0 else sl.min
        outs = cfg["observer"].get("custom_outputs", ("p", "e", "lam"))
        for name, cb in self.custom.items():
            cb.value = name in outs
        self.poles_full.value = ", ".join(f"{p:g}" for p in cfg["observer"]["poles_full"])
        self.poles_et.value = ", ".join(f"{p:g}" for p in cfg["observer"]["poles_elev_travel"])
        self._loading = False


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
            self.message.content = error_text(reply.get("error", {}), "nothing changed")

    def _button(self, which: str) -> None:
        if which == "Revert":
            self._note = ""
            self.load_active()
            self.message.content = "draft discarded: showing the active design"
            return
        if which == "Reset to report":
            draft = _copy(self.report)
            draft.pop("rate_hz", None)
            if not draft:
                self.message.content = "the service sent no report configuration"
                return
            self.draft = draft
            with self.client.atomic():
                self._show_draft(draft)
            self._note = "draft set to the report's values; "
            self.message.content = self._note + "press **Apply** to fly them"
            self.request_preview()
            return
        self._note = ""
        if self._invalid:
            self.message.content = ("Apply refused: " + "; ".join(self._invalid.values())
                                    + " (fix it, or Revert)")
            return
        reply = self.link.set_config(self.draft)
        if reply.get("ok"):
            self.load_active(reply)
            self.message.content = f"applied at tick {reply.get('applied_seq')}"
        else:
            self.message.content = error_text(reply.get("error", {}), "the loop keeps its gains")

    def show_design(self, reply: dict[str, Any], previewing: bool = False) -> None:
        """Gains as labelled tables, the pole map, and the step responses (draft over active)."""
        d = reply["design"]
        mode = d["mode"]
        states = MODE[mode].states          # a state-feedback mode's K acts on these
        fb = d.get(mode) if states else None
        parts = [f"<b>{'preview' if previewing else 'active'}</b>: {html.escape(MODE[mode].label)} + "
                 f"{html.escape(EST_LABELS[d['estimator']])}"]
        if fb:
            parts.append(matrix_table("K", fb["K"], INPUT_LABELS, states))
            parts.append(matrix_table("P", fb["P"], INPUT_LABELS, ("p_c", "ė_c")))
        ob = d["observer"]
        observing = d["estimator"] != "derivative"
        if observing:
            outs = tuple(OUT_LABELS.get(o, o) for o in ob.get("outputs", ("p", "e", "lam")))
            parts.append(matrix_table(f"L ({ob['name']})", ob["L"], FULL_STATES, outs))
        self.gains.content = "".join(parts)
        groups = [("closed loop", "#1f77b4", d["closed_loop"]["poles"])]
        if observing:
            groups.append((f"observer ({ob['name']})", "#ff7f0e", ob["poles"]))
        self.polemap.content = pole_map_svg(groups)
        step = reply.get("step")
        if step and step["inputs"]:
            y, t = np.array(step["y"]), np.array(step["t"])
            ins, outs = step["inputs"], step["outputs"]
            pairs = diagonal(ins, outs)
            names = tuple(f"{_pretty(outs[o])} from {_pretty(ins[i])}" for i, o in pairs)
            curves = [y[i][o] for i, o in pairs]
            if not previewing:
                self._active_step = (t, names, curves)
            act_t, act_names, act_curves = self._active_step or (t, names, curves)
            same_t = len(act_t) == len(t) and np.allclose(act_t, t)
            overlay = [np.asarray(c) for c in act_curves] if same_t and act_names == names else []
            labels = tuple(f"draft: {n}" for n in names) + tuple(f"active: {n}" for n in names[:len(overlay)])
            with self.client.atomic():
                if labels != self._step_names:
                    self._step_names = labels
                    self.predicted.series = self._step_series(labels, n_overlay=len(overlay))
                self.predicted.data = (t, *curves, *overlay)
            if previewing:
                self.message.content = f"{self._note}preview: press **Apply** to fly it"

    @staticmethod
    def _step_series(labels: tuple[str, ...], n_overlay: int = 0) -> tuple:
        colours = ("#1f77b4", "#d62728")
        n_draft = len(labels) - n_overlay
        return (up.Series(label="t [s]"),
                *[up.Series(label=lbl, stroke=colours[i % 2], width=2) for i, lbl in enumerate(labels[:n_draft])],
                *[up.Series(label=lbl, stroke=colours[i % 2], width=1, dash=[6, 4])
                  for i, lbl in enumerate(labels[n_draft:])])


def read_weight(text: str, positive: bool) -> tuple[float, str, bool]:
    """A typed weight: (value, problem, final). ``problem`` is '' for a valid weight; ``final``
    says no further typing can make the text a valid weight (letters, a negative number, NaN)
    rather than an entry still being typed ('', '1e', '0' on the way to '0.5')."""
    t = text.strip()
    if len(t) > 32:
        return math.nan, "more than 32 characters is no weight", True
    try:
        v = float(t)
    except ValueError:
        unfinished = PARTIAL.fullmatch(t) is not None
        return math.nan, (f"`{html.escape(t)}` is not a number" if t else "empty"), not unfinished
    if not math.isfinite(v):
        return v, f"`{html.escape(t)}` refused: a weight must be a finite number", True
    if v < 0:
        return v, f"{v:g} refused: it must be {'> 0' if positive else '>= 0'}".replace("-", "\u2212"), True
    if positive and v == 0:
        return v, "0 refused: it must be > 0 (R must be positive definite)", False
    return v, "", False


def error_text(err: dict[str, Any], consequence: str) -> str:
    """A rejected design's message, naming the entry at fault."""
    field = str(err.get("field") or "")
    where = FIELD_LABELS.get(field, field) or str(err.get("code", "error"))
    return f"**{html.escape(where)}**: {html.escape(str(err.get('message', '')))} ({consequence})"


def matrix_table(name: str, M: Any, rows: tuple[str, ...], cols: tuple[str, ...]) -> str:
    """A gain matrix as an HTML table with its row and column names (numerical zeros as 0)."""
    A = np.atleast_2d(np.asarray(M, dtype=float))
    tiny = 1e-9 * max(1.0, float(np.abs(A).max()) if A.size else 1.0)
    A = np.where(np.abs(A) < tiny, 0.0, A)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols[:A.shape[1]])
    body = "".join(f"<tr><th>{html.escape(rows[i] if i < len(rows) else str(i))}</th>"
                   + "".join(f"<td>{v:.4g}</td>" for v in A[i]) + "</tr>" for i in range(A.shape[0]))
    return (f'<table data-matrix="{html.escape(name)}" style="font:12px monospace;border-collapse:collapse;'
            f'margin:4px 0"><caption style="text-align:left;font-weight:600">{html.escape(name)}</caption>'
            f"<tr><th></th>{head}</tr>{body}</table>")


def diagonal(ins: list[str], outs: list[str]) -> list[tuple[int, int]]:
    """The diagonal step responses (input, output index): each reference ``x_c`` to its output ``x``."""
    return [(i, outs.index(r[:-2])) for i, r in enumerate(ins) if r.endswith("_c") and r[:-2] in outs]


def _pretty(name: str) -> str:
    return PRETTY.get(name, name)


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

