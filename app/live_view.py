"""What every browser sees alike: the 3D rig with ghosts, live plots and the status bar.

Updated by the console's frame thread at ~30 Hz from the link's decimated telemetry.
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as up

from app.link import C, RigLink
from app.scene import HelicopterModel, add_helicopter, add_table
from app.status import SOFT_MARGIN, Limits, badges, bar_html
from backend.control.signals import R_EC, R_PC
from plant.params import HeliParams
from plant.signals import E, LAM, P, VB, VF, Y_E, Y_LAM, Y_P

PLOTS = (
    ("Pitch [rad]", (("p", "y_p", "#1f77b4"), ("p estimate", "xhat_p", "#ff7f0e"), ("p_c", "r_p_c", "#2ca02c"))),
    ("Elevation [rad]", (("e", "y_e", "#1f77b4"), ("e estimate", "xhat_e", "#ff7f0e"), ("e_c", "r_e_c", "#2ca02c"))),
    ("Elevation rate [rad/s]", (("edot estimate", "xhat_edot", "#ff7f0e"), ("edot_c", "r_edot_c", "#2ca02c"))),
    ("Travel rate [rad/s]", (("lamdot estimate", "xhat_lamdot", "#ff7f0e"),
                             ("lamdot_c", "r_lamdot_c", "#2ca02c"))),
    ("Motor volts [V]", (("Vf", "u_Vf", "#d62728"), ("Vb", "u_Vb", "#9467bd"))),
    ("Estimation error y - C xhat [rad]", (("p", "err_p", "#1f77b4"), ("e", "err_e", "#ff7f0e"),
                                          ("lam", "err_lam", "#2ca02c"))),
)


PLOT_EVERY = 3


def _column(rows: np.ndarray, name: str) -> np.ndarray:
    if name.startswith("err_"):
        m = name[4:]
        return rows[:, C["y_" + m]] - rows[:, C["xhat_" + m]]
    return rows[:, C[name]]


class LiveView:
    """Scene and plots on the server (broadcast to every client), refreshed by :meth:`update`."""

    def __init__(self, server: viser.ViserServer, prm: HeliParams, rig: str) -> None:
        self.server, self.rig = server, rig
        # default lights without shadows and no environment map: a browser rendering in
        # software keeps its frame rate, and a connecting browser loads no HDR image
        server.scene.configure_environment_map(None)
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        add_table(server.scene)
        self.heli: HelicopterModel = add_helicopter(server.scene, "/rig", prm)
        self.ghost_est = add_helicopter(server.scene, "/ghost_estimate", prm, opacity=0.25, tint=(255, 160, 60))
        self.ghost_ref = add_helicopter(server.scene, "/ghost_reference", prm, opacity=0.2, tint=(80, 200, 120))
        gui = server.gui
        self.limits = Limits(e_top=prm.e_max - SOFT_MARGIN, pitch=prm.pitch_limit - SOFT_MARGIN)
        with gui.add_folder("Live plots", order=0):
            self.paused = gui.add_checkbox("Pause (all browsers)", initial_value=False)
            self.window = gui.add_slider("Window [s]", min=5.0, max=60.0, step=1.0, initial_value=20.0)
            empty = np.zeros(1)
            self.plots = []
            for title, series in PLOTS:
                handle = gui.add_uplot(
                    data=(empty, *[empty for _ in series]),
                    series=(up.Series(label="t [s]"), *[up.Series(label=lbl, stroke=c, width=1.5)
                                                       for lbl, _, c in series]),
                    title=title, scales={"x": up.Scale(time=False, auto=True)},
                    legend=up.Legend(show=True), aspect=2.2)
                self.plots.append((handle, series))
        self.frames_sent = 0

    def status_html(self, link: RigLink) -> str:
        """The status bar every console shows (badges, then mode, rate and who armed or killed last)."""
        st, hl = link.status, link.health
        tm = link.latest
        flags = int(tm.flags) if tm is not None else 0
        y = (float(tm.y[Y_P]), float(tm.y[Y_E]), float(tm.y[Y_LAM])) if tm is not None else None
        items = badges(st, flags, link.connected or bool(link.replay), link.replay, link.recorder, y, self.limits)
        rate = hl.get("rate_hz", 0)
        detail = (f"rig {self.rig} · {st.get('mode', '?')} + {st.get('estimator', '?')} · "
                  f"{rate if isinstance(rate, (int, float)) else 0:.0f} Hz"
                  + (f" · {link.last_actor}" if link.last_actor else ""))
        return bar_html(items, detail)

    def update(self, link: RigLink, dt: float) -> None:
        tm = link.latest
        if tm is not None:
            p, e, lam = (tm.y[i] for i in (Y_P, Y_E, Y_LAM))
            self.heli.pose(p, e, lam)
            self.heli.spin_rotors(tm.u[VF], tm.u[VB], dt)
            self.ghost_est.pose(tm.xhat[P], tm.xhat[E], tm.xhat[LAM])
            e_ref = tm.r[R_EC] if tm.mode == "pd" else e
            self.ghost_ref.pose(tm.r[R_PC], e_ref, lam)
        # poses go out every frame (30 Hz); plots every PLOT_EVERY-th frame, so a browser that
        # renders in software still keeps up
        if not self.paused.value and self.frames_sent % PLOT_EVERY == 0:
            rows = link.buffer.window(self.window.value, max_points=300)
            if len(rows) > 1:
                t = rows[:, C["t"]]
                for handle, series in self.plots:
                    handle.data = (t, *[_column(rows, col) for _, col, _ in series])
        self.frames_sent += 1
