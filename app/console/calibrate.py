"""The calibration wizard: one browser's "Calibration" folder, step by step.

Each step says what to do and shows what the backend measured: rest (zero the encoders, the
reading steady), hover (V_s* from the volts that hold the arm level in feed-forward), pitch trim
(the V_d that holds p = 0), review (old and new rig side by side with the gains they give) and
Save. Everything is measured, checked and written by the backend behind
``helilab/<rig>/calibration``; the panel only asks and shows. Callbacks queue the request on
the pool; while a step runs the panel follows it from a short-lived thread of its own.
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import viser

from app.console.link import RigLink

log = logging.getLogger(__name__)
FOLLOW_S = 0.5          # how often a running step is asked for its progress
FOLLOW_FOR_S = 180.0    # a step followed longer than this is left to the Refresh button
LEVEL_S = (2.0, 120.0, 15.0)   # a measurement's level seconds: min, max (the backend refuses others), default

REST = ("**1 · Rest.** Land and disarm, rest the arm on the table and let it come to a stop. "
        "*Zero encoders* makes this pose read p = 0, λ = 0 and e = −e_off (the rig file's); the wizard "
        "then checks the reading stays steady for a second.")
HOVER = ("**2 · Hover.** Switch to feed-forward, Arm, climb with the stick and hold the arm level. "
         "*Measure hover* averages V_s over half-second windows where |e| < 1°, |ė| < 0.02 rad/s and "
         "|p| < 2°, until *Level* seconds of them (15 by default): that is V_s*.")
TRIM = ("**3 · Pitch trim.** Keep it level and hold the pitch at 0 with the stick's sideways axis. "
        "*Measure trim* averages the V_d that holds it there (the imbalance that shows as drift), for the "
        "same *Level* seconds.")
REVIEW = ("**4 · Review and save.** *Review* shows the rig as it is and as measured, with the gains each "
          "gives. Land and disarm, then *Save*: the rig file is rewritten (the old one kept as a dated "
          "backup) and the backend flies the new design from the next tick.")
ROWS = (("v_s_star", "V_s* [V]", "{:.4f}"), ("v_d_trim", "V_d trim [V]", "{:+.4f}"), ("k_f", "K_f [N/V]", "{:.4f}"),
        ("pitch_imbalance", "imbalance [N m]", "{:+.2e}"), ("K1", "K1", "{:.4f}"), ("K2", "K2", "{:.4f}"),
        ("K3", "K3", "{:.4f}"))


def level_seconds(value: Any) -> float:
    """A browser's level seconds as the backend takes them: within :data:`LEVEL_S`, the default
    for anything that is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        return LEVEL_S[2]
    if isinstance(value, bool) or not math.isfinite(v):
        return LEVEL_S[2]
    return min(max(v, LEVEL_S[0]), LEVEL_S[1])


def _fmt_k(rows: list[list[float]]) -> str:
    return "<br>".join("[" + ", ".join(f"{v:.2f}" if abs(v) > 5e-3 else "0" for v in row) + "]" for row in rows)


def review_html(review: dict[str, Any]) -> str:
    """Old and new rig side by side (an HTML table, ``data-review``)."""
    old, new = review.get("old", {}), review.get("new", {})
    cells = []
    for key, label, fmt in ROWS:
        try:
            a, b = fmt.format(float(old[key])), fmt.format(float(new[key]))
        except (KeyError, TypeError, ValueError):
            continue
        mark = ' style="font-weight:bold"' if a != b else ""
        cells.append(f"<tr><th>{label}</th><td>{a}</td><td{mark}>{b}</td></tr>")
    for key, label in (("lqr_K", "LQR K"), ("lqr_i_K", "LQR + I K")):
        try:
            cells.append(f"<tr><th>{label}</th><td>{_fmt_k(old[key])}</td><td>{_fmt_k(new[key])}</td></tr>")
        except (KeyError, TypeError, ValueError):
            continue
    return ('<table data-review="1" style="font-size:0.8em;border-collapse:collapse">'
            "<tr><th></th><th>now</th><th>measured</th></tr>" + "".join(cells) + "</table>")


def error_text(err: dict[str, Any]) -> str:
    return f"**refused** (`{html.escape(str(err.get('code', '?')))}`): {html.escape(str(err.get('message', '')))}"


def measured_text(res: dict[str, Any], what: str, unit: str = "V") -> str:
    """A measurement's progress or result in words."""
    if not res:
        return "not measured yet"
    level = f"{float(res.get('level_s', 0)):.1f} of {float(res.get('need_s', 0)):.0f} s level"
    if "value" not in res:
        return f"measuring: {level} so far (hold it level)" if res.get("running") else f"stopped: {level}"
    value = (f"{what} = **{float(res['value']):.3f} {unit}** ± {float(res.get('spread', 0)):.3f} (spread of "
             f"{int(res.get('blocks', 0))} windows, standard error {float(res.get('sem', 0)):.4f})")
    return f"measuring: {value}, {level}" if res.get("running") else f"measured: {value}"


def rest_text(res: dict[str, Any]) -> str:
    if not res:
        return "not zeroed yet"
    if res.get("checking"):
        return "zeroed; checking the reading is steady…"
    r, s = res.get("reading_deg", {}), res.get("spread_deg", {})
    try:
        reading = ", ".join(f"{n} {float(r[n]):+.2f}° ± {float(s[n]):.2f}" for n in ("p", "e", "lam"))
    except (KeyError, TypeError, ValueError):
        reading = "?"
    return f"zeroed at {html.escape(str(res.get('at', '')))}: {reading} — " + \
        ("**steady**" if res.get("steady") else "**not steady**: let the arm rest and zero again")


class CalibrationPanel:
    """One browser's calibration folder, made for a page whose role calibrates (the operator, a
    TA holding the lease; never on a replay) and taken off it with :meth:`remove`."""

    def __init__(self, client: viser.ClientHandle, link: RigLink, pool: ThreadPoolExecutor) -> None:
        self.client, self.link, self.pool = client, link, pool
        self.closed = False
        self._following = threading.Lock()
        gui = client.gui
        self.folder = gui.add_folder("Calibration", order=12, expand_by_default=False)
        with self.folder:
            self.current = gui.add_markdown("")
            gui.add_markdown(REST)
            self.zero = gui.add_button("Zero encoders", hint="disarmed, the arm resting on the table")
            self.zero.on_click(lambda _: self.pool.submit(self.ask, {"do": "zero"}))
            self.rest_md = gui.add_markdown("")
            gui.add_markdown(HOVER)
            ff = gui.add_button("Feed-forward", hint="switch the controller to feed-forward (Part 1)")
            ff.on_click(lambda _: self.pool.submit(self._feedforward))
            self.level_s = gui.add_number("Level [s]", initial_value=LEVEL_S[2], min=LEVEL_S[0], max=LEVEL_S[1],
                                          step=1.0, hint="seconds of level flight each measurement averages")
            hover = gui.add_button_group("Hover", options=("Measure hover", "Stop"))
            hover.on_click(lambda ev: self.pool.submit(self.ask, self._measure("hover")
                                                       if ev.target.value == "Measure hover" else {"do": "stop"}))
            self.hover_md = gui.add_markdown("")
            gui.add_markdown(TRIM)
            trim = gui.add_button_group("Trim", options=("Measure trim", "Stop"))
            trim.on_click(lambda ev: self.pool.submit(self.ask, self._measure("trim")
                                                      if ev.target.value == "Measure trim" else {"do": "stop"}))
            self.trim_md = gui.add_markdown("")
            gui.add_markdown(REVIEW)
            self.who = gui.add_text("Calibrated by", initial_value=f"browser {client.client_id}",
                                    hint="written into the rig file's comment (letters, digits, space, _ . @ : + -)")
            done = gui.add_button_group("Rig file", options=("Review", "Save", "Refresh"))
            done.on_click(lambda ev: self.pool.submit(self._rig_file, ev.target.value))
            self.message = gui.add_markdown("")
            self.review = gui.add_html("")
        self.pool.submit(self.ask, {})            # the wizard's state, shown once it answers

    def remove(self) -> None:
        """Take the wizard off the page (the role no longer calibrates); a step it follows stops
        being followed."""
        self.closed = True
        self.folder.remove()

    # --- requests (on the pool) ---------------------------------------------------------
    def _measure(self, step: str) -> dict[str, Any]:
        """The measure request for ``step`` with the page's level seconds (a browser's number: kept
        within :data:`LEVEL_S`, the default when it is not a finite number)."""
        return {"do": "measure", "step": step, "seconds": level_seconds(self.level_s.value)}

    def _query(self, body: dict[str, Any]) -> dict[str, Any]:
        """One request through the browser's link (which checks the role and adds the lease's epoch and key)."""
        return self.link.calibration(body)

    def ask(self, body: dict[str, Any]) -> dict[str, Any]:
        """Send one request, show the reply; follow the wizard while a step runs."""
        reply = self._query(body)
        if reply.get("ok"):
            self.show(reply)
            if body.get("do") in ("zero", "measure"):
                threading.Thread(target=self._follow, daemon=True, name="helilab-calibration").start()
        else:
            self.message.content = error_text(reply.get("error", {}))
        return reply

    def _feedforward(self) -> None:
        reply = self.link.set_config({"mode": "feedforward"})
        self.message.content = ("controller: feed-forward (V_s = V_s* − 3·y, V_d = x)" if reply.get("ok")
                                else error_text(reply.get("error", {})))

    def _rig_file(self, which: str) -> None:
        if which == "Review":
            reply = self.ask({"do": "review"})
            if reply.get("ok"):
                self.message.content = "review: the rig now and as measured (bold: what changes)"
        elif which == "Save":
            reply = self.ask({"do": "save", "who": str(self.who.value)[:64]})
            if reply.get("ok"):
                saved = reply["state"].get("saved", {})
                self.message.content = (f"**saved** by {html.escape(str(saved.get('by', '')))}: "
                                        f"`{html.escape(str(saved.get('file', '')))}` (the old one kept as "
                                        f"`{html.escape(str(saved.get('backup', '')))}`); the backend flies "
                                        "the new design")
        else:
            self.ask({})

    def _follow(self) -> None:
        if not self._following.acquire(blocking=False):
            return                         # already following
        try:
            end = time.monotonic() + FOLLOW_FOR_S
            while not self.closed and time.monotonic() < end:
                time.sleep(FOLLOW_S)
                reply = self._query({})
                if not reply.get("ok"):
                    return
                self.show(reply)
                st = reply["state"]
                if not st.get("measuring") and not st["steps"].get("rest", {}).get("checking"):
                    return
        finally:
            self._following.release()

    # --- showing ------------------------------------------------------------------------
    def show(self, reply: dict[str, Any]) -> None:
        st = reply.get("state", {})
        steps = st.get("steps", {})
        cur = st.get("current", {})
        try:
            self.current.content = (f"rig file `{html.escape(str(st.get('rig_file', '')))}`: V_s* "
                                    f"{float(cur['v_s_star']):.3f} V, V_d trim {float(cur['v_d_trim']):+.3f} V, "
                                    f"e_off {float(cur['e_off_deg']):.1f}°")
        except (KeyError, TypeError, ValueError):
            pass
        with self.client.atomic():
            self.rest_md.content = rest_text(steps.get("rest", {}))
            self.hover_md.content = measured_text(steps.get("hover", {}), "V_s*")
            self.trim_md.content = measured_text(steps.get("trim", {}), "V_d trim")
            if "review" in reply:
                self.review.content = review_html(reply["review"])
