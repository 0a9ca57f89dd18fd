"""What every browser sees alike: the 3D rig with ghosts, live plots and the status bar.

Updated by the console's frame thread at ~30 Hz from the link's decimated telemetry.
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as up

from app.link import C, RigLink
from app.scene import HelicopterModel, add_helicopter, add_table
from backend.control.faults import F_DEADMAN, fault_names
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
        add_table(server.scene)
        self.heli: HelicopterModel = add_helicopter(server.scene, "/rig", prm)
        self.ghost_est = add_helicopter(server.scene, "/ghost_estimate", prm, opacity=0.25, tint=(255, 160, 60))
        self.ghost_ref = add_helicopter(server.scene, "/ghost_reference", prm, opacity=0.2, tint=(80, 200, 120))
        gui = server.gui
        self.status_md = gui.add_markdown("**connecting…**", order=-10)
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

    def status_text(self, link: RigLink) -> str:
        st, hl = link.status, link.health
        rp = link.replay
        if rp:
            state = "⏸ paused" if rp["paused"] else ("⏹ ended: seek or Play" if rp["t"] >= rp["duration"] else "▶ playing")
            return (f"**replay `{rp.get('file', self.rig)}`** · {state} · {rp['t']:.1f} / {rp['duration']:.1f} s "
                    f"at {rp['speed']:g}× · recorded mode {st.get('mode', '?')} + {st.get('estimator', '?')}")
        if not link.connected:
            return f"**rig `{self.rig}`** · 🔴 no telemetry from the backend"
        armed = "🟢 **ARMED**" if st.get("armed") else "⚪ disarmed"
        flags = int(link.latest.flags) if link.latest is not None else 0
        faults = [f for f in fault_names(flags) if f != "saturated"]
        fault_txt = ", ".join(faults) if faults else "none"
        if flags & F_DEADMAN:
            fault_txt += " (no joystick: holding hover)"
        return (f"**rig `{self.rig}`** · connected · {st.get('mode', '?')} + {st.get('estimator', '?')} · "
                f"{hl.get('rate_hz', 0):.0f} Hz, lateness p99 {hl.get('lateness_p99_ms', 0):.2f} ms · "
                f"{armed} · faults: {fault_txt}")

    def update(self, link: RigLink, dt: float) -> None:
        tm = link.latest
        if tm is not None:
            p, e, lam = (tm.y[i] for i in (Y_P, Y_E, Y_LAM))
            self.heli.pose(p, e, lam)
            self.heli.spin_rotors(tm.u[VF], tm.u[VB], dt)
            self.ghost_est.pose(tm.xhat[P], tm.xhat[E], tm.xhat[LAM])
            e_ref = tm.r[R_EC] if tm.mode == "pd" else e
            self.ghost_ref.pose(tm.r[R_PC], e_ref, lam)
        self.status_md.content = self.status_text(link)
        # poses go out every frame (30 Hz); plots every PLOT_EVERY-th frame, so a browser that
        # renders in software still keeps up
        if not self.paused.value and self.frames_sent % PLOT_EVERY == 0:
            rows = link.buffer.window(self.window.value, max_points=300)
            if len(rows) > 1:
                t = rows[:, C["t"]]
                for handle, series in self.plots:
                    handle.data = (t, *[_column(rows, col) for _, col, _ in series])
        self.frames_sent += 1
