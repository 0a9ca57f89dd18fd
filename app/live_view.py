"""What every browser sees alike: the 3D rig with its ghosts, and the status bar's content.

Updated by the console's frame thread at ~30 Hz from the link's decimated telemetry.
"""

from __future__ import annotations

import numpy as np
import viser

from app.link import RigLink
from app.scene import HelicopterModel, add_helicopter, add_table
from app.status import SOFT_MARGIN, Limits, badges, bar_html
from backend.control.signals import R_EC, R_PC
from plant.params import HeliParams
from plant.signals import E, LAM, P, VB, VF, Y_E, Y_LAM, Y_P

PLOT_EVERY = 6      # plots at 5 Hz, poses at 30 Hz


class LiveView:
    """The scene on the server (broadcast to every client), refreshed by :meth:`update`."""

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
        self.limits = Limits(e_top=prm.e_max - SOFT_MARGIN, pitch=prm.pitch_limit - SOFT_MARGIN)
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
        self.frames_sent += 1

    def plots_due(self) -> bool:
        """Poses go out every frame (30 Hz), plots every PLOT_EVERY-th (5 Hz), so a browser
        that renders in software still keeps up."""
        return self.frames_sent % PLOT_EVERY == 0
