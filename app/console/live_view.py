"""What every signed-in browser sees alike: the 3D rig with its ghosts, and the status bar's content.

The pose is computed once per frame (:class:`LiveView`, ~30 Hz, from the link's latest
telemetry), its frames' quaternions with it; each browser that may see the rig has its own copy
of the scene (:class:`ClientScene`, on the client's scene), built when it signs in and removed
when it signs out, so a page that never signed in receives no scene at all. A frame costs one
``atomic()`` per browser and one orientation message per node that turned: the quaternions are
not recomputed, compared and copied per browser, as the handles' setters would (that was most
of a frame's cost with fifty spectators).
"""

from __future__ import annotations

from dataclasses import dataclass

import viser

from app.console.link import RigLink
from app.console.scene import HelicopterModel, add_helicopter, add_table, orientations, rotor_orientations, spun
from app.console.status import SOFT_MARGIN, Limits, badges, bar_html
from backend.control.modes import MODE
from backend.control.signals import R_EC, R_PC
from plant.geometry import rig_geometry
from plant.params import HeliParams
from plant.signals import E, LAM, P, VB, VF, Y_E, Y_LAM, Y_P

try:                                       # the message the handles' ``wxyz`` setter queues
    from viser._messages import SetOrientationMessage
except ImportError:                        # pragma: no cover (another viser): the handles are used
    SetOrientationMessage = None

PLOT_EVERY = 6      # plots at 5 Hz, poses at 30 Hz


@dataclass(frozen=True)
class Pose:
    """One frame of the scene: measured, estimated and reference (p, e, λ) [rad], rotor angles [rad]."""

    measured: tuple[float, float, float]
    estimate: tuple[float, float, float]
    reference: tuple[float, float, float]
    rotors: tuple[float, float]
    # quaternions of the rig's frames and rotors, then each ghost's frames (:data:`ClientScene` order)
    orientations: tuple[tuple[float, ...], ...] = ()


class ClientScene:
    """One browser's rig, its ghosts and the table (client-scoped scene nodes)."""

    def __init__(self, client: viser.ClientHandle, prm: HeliParams) -> None:
        scene = client.scene
        # default lights without shadows and no environment map: a browser rendering in
        # software keeps its frame rate, and a connecting browser loads no HDR image
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.table = add_table(scene)
        self.heli: HelicopterModel = add_helicopter(scene, "/rig", prm)
        self.ghost_est = add_helicopter(scene, "/ghost_estimate", prm, opacity=0.25, tint=(255, 160, 60))
        self.ghost_ref = add_helicopter(scene, "/ghost_reference", prm, opacity=0.2, tint=(80, 200, 120))
        self.shown: Pose | None = None
        # the node of each of a pose's orientations, and what each was last sent
        self.names = self.heli.frame_names + self.ghost_est.frame_names[:3] + self.ghost_ref.frame_names[:3]
        self.sent: dict[str, tuple[float, ...]] = {}
        self._queue = getattr(scene, "_queue_scene_message", None) if SetOrientationMessage else None

    def apply(self, pose: Pose) -> None:
        """Pose the models (call inside the client's ``atomic()``); an unchanged pose sends nothing,
        and a node that did not turn is not sent again."""
        if pose == self.shown:
            return
        if self._queue is not None and len(pose.orientations) == len(self.names):
            for name, wxyz in zip(self.names, pose.orientations):
                if self.sent.get(name) != wxyz:
                    self.sent[name] = wxyz
                    self._queue(SetOrientationMessage(name, wxyz))
        else:
            self.heli.pose(*pose.measured)
            self.heli.turn_rotors(pose.rotors)
            self.ghost_est.pose(*pose.estimate)
            self.ghost_ref.pose(*pose.reference)
        self.shown = pose

    def remove(self) -> None:
        for model in (self.heli, self.ghost_est, self.ghost_ref):
            model.remove()
        self.table.remove()


class LiveView:
    """The frame's pose and status, computed once for every browser by :meth:`update`."""

    def __init__(self, prm: HeliParams, rig: str) -> None:
        self.prm, self.rig = prm, rig
        self.limits = Limits(e_top=prm.e_max - SOFT_MARGIN, pitch=prm.pitch_limit - SOFT_MARGIN)
        self.frames_sent = 0
        self.pose: Pose | None = None
        self._rotors = (0.0, 0.0)
        geo = rig_geometry(prm)
        self._axes = (geo.joints[0].axis, geo.joints[1].axis, geo.joints[2].axis)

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

    def update(self, link: RigLink, dt: float) -> Pose | None:
        """This frame's pose from the latest telemetry (None before the first)."""
        tm = link.latest
        if tm is not None:
            p, e, lam = (float(tm.y[i]) for i in (Y_P, Y_E, Y_LAM))
            self._rotors = spun(self._rotors, float(tm.u[VF]), float(tm.u[VB]), dt)
            e_ref = float(tm.r[R_EC]) if MODE[tm.mode].follows_e_c else e
            est, ref = (float(tm.xhat[P]), float(tm.xhat[E]), float(tm.xhat[LAM])), (float(tm.r[R_PC]), e_ref, lam)
            turns = (orientations(self._axes, p, e, lam) + rotor_orientations(self._rotors)
                     + orientations(self._axes, *est) + orientations(self._axes, *ref))
            self.pose = Pose((p, e, lam), est, ref, self._rotors, turns)
        self.frames_sent += 1
        return self.pose

    def plots_due(self) -> bool:
        """Poses go out every frame (30 Hz), plots every PLOT_EVERY-th (5 Hz), so a browser
        that renders in software still keeps up."""
        return self.frames_sent % PLOT_EVERY == 0
