"""The pilot's stick: a pad pinned to a corner of each browser's view, dragged in screen space.

The pad is a scene node that follows this browser's camera (it is re-placed at a fixed spot
of the view after every camera move), so it stays on screen in every camera preset and
beside any panel. A drag on it reads the pointer's screen displacement from where it was
grabbed: right is ``x > 0``, down the screen is ``y > 0`` (the bus's gamepad convention, so
pushing up the screen climbs), and one pad radius is full deflection, saturating at ±1.
The backend applies the lab's dead zone; the console limits how fast the stick may jump
and springs it back to the centre on release.

Keyboard: W/A/S/D deflect the stick fully while their key repeats, space is KILL. The toolkit's
page also moves its 3D camera on W/A/S/D, Q/E and the arrows; the console's page script
(:data:`KEYS_NOT_CAMERA`) keeps those keys from the camera, so they fly the stick (W/A/S/D), move
a focused slider (the arrows) and never the view: the camera moves with the mouse, touch and the
presets only.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser
import viser.transforms as vtf

PAD_DISTANCE = 0.3          # m in front of the camera (inside the near half of the scene)
MAX_RATE = 5.0             # largest change of an axis per second: centre to full stick in 0.2 s
KEY_HOLD_S = 0.6            # a key holds its deflection this long after its last repeat
ALIVE_S = 0.3               # the page must prove it is alive this often for held = true
# W/A/S/D only: the arrow keys also move a focused slider, and must not fly the rig as well
KEYS = {"W": (0.0, -1.0), "S": (0.0, 1.0), "A": (-1.0, 0.0), "D": (1.0, 0.0)}
CAMERA_KEYS = ("KeyW", "KeyA", "KeyS", "KeyD", "KeyQ", "KeyE", "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight")
# Run once in each page: a keydown of a camera key stops at the document's root element. The
# hotkeys (the stick's commands, KILL) listen on that element and still hear it, a slider hears
# its arrows first (its own element), and the camera's listener, on the document above, never does.
KEYS_NOT_CAMERA = """(() => {
  if (window.__helilabKeysNotCamera) return;
  window.__helilabKeysNotCamera = true;
  const camera = new Set(%s);
  document.documentElement.addEventListener("keydown", (e) => {
    if (camera.has(e.code)) e.stopPropagation();
  });
})();""" % json.dumps(list(CAMERA_KEYS))


@dataclass(frozen=True)
class PadPlace:
    """Where the pad sits in the view: centre in normalised device coordinates, radius.

    ``ndc`` (x, y) in [-1, 1] (x right, y up); ``radius`` as a fraction of the view height.
    """

    ndc: tuple[float, float]
    radius: float


LABEL_KEYS, LABEL_TOUCH = "stick: drag · W/A/S/D · space = KILL", "stick: drag"
PHONE_PAD_RADIUS = 0.065     # of the view's height: 55 px on a 390 × 844 phone, a thumb's reach


def pad_place(aspect: float) -> PadPlace:
    """Lower left of the view, under the left thumb and clear of the rig, which the default
    view puts in the middle (landscape) or the top half (portrait). On a phone the control
    panel covers the right two thirds of the lower half: the pad keeps to the strip left of it."""
    if aspect >= 1.0:
        return PadPlace((-1.0 + 0.32 / aspect, -0.55), 0.13)
    return PadPlace((-1.0 + (2 * PHONE_PAD_RADIUS + 0.02) / aspect, -0.62), PHONE_PAD_RADIUS)


def camera_basis(position: np.ndarray, look_at: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose columns are the view's right, up and backward directions."""
    f = np.asarray(look_at, float) - np.asarray(position, float)
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, float))
    if np.linalg.norm(r) < 1e-9:                 # looking along up: any right will do
        r = np.cross(f, np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.9 else np.array([1.0, 0.0, 0.0]))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    return np.column_stack([r, u, -f])


def pad_pose(position: np.ndarray, look_at: np.ndarray, up: np.ndarray, fov: float, aspect: float,
             place: PadPlace, distance: float = PAD_DISTANCE) -> tuple[np.ndarray, np.ndarray, float]:
    """World position (3,) [m], orientation wxyz (4,) and radius [m] of the pad for a camera.

    ``fov`` is the vertical field of view [rad]; the pad faces the camera (its local z
    points back at it, local x right, local y up the screen).
    """
    R = camera_basis(position, look_at, up)
    half_h = distance * math.tan(fov / 2)
    centre = (np.asarray(position, float) - distance * R[:, 2]
              + place.ndc[0] * half_h * aspect * R[:, 0] + place.ndc[1] * half_h * R[:, 1])
    return centre, vtf.SO3.from_matrix(R).wxyz, place.radius * 2 * half_h


def deflection(start: tuple[float, float], end: tuple[float, float], width_px: float, height_px: float,
               radius_frac: float) -> tuple[float, float]:
    """Stick axes (x right, y down) in [-1, 1] from a drag between two screen positions.

    ``start`` and ``end`` are OpenCV screen coordinates in [0, 1] (u right, v down);
    one pad radius (``radius_frac`` of the view height) is full deflection.
    """
    r_px = max(radius_frac * height_px, 1.0)
    dx = (end[0] - start[0]) * width_px / r_px
    dy = (end[1] - start[1]) * height_px / r_px
    if not (math.isfinite(dx) and math.isfinite(dy)):
        return 0.0, 0.0
    return float(np.clip(dx, -1.0, 1.0)), float(np.clip(dy, -1.0, 1.0))


def slew(current: tuple[float, float], target: tuple[float, float], step: float) -> tuple[float, float]:
    """Move ``current`` towards ``target`` by at most ``step`` per axis (the jump limit)."""
    return tuple(c + float(np.clip(t - c, -step, step)) for c, t in zip(current, target))  # type: ignore[return-value]


def keys_not_camera(client: viser.ClientHandle) -> None:
    """Send :data:`KEYS_NOT_CAMERA` to this browser's page (the toolkit's own message for running
    a script in a page; it has no public per-client call for it)."""
    from viser._messages import RunJavascriptMessage

    client._websock_connection.queue_message(RunJavascriptMessage(source=KEYS_NOT_CAMERA))


class PilotStick:
    """One browser's stick: the pad, its drag, the keys and the page's proof of life.

    :meth:`command` is what the sender puts on the bus at 100 Hz: ``(x, y, held)``, with
    ``held`` true only while a drag or key is active *and* the page has answered within
    :data:`ALIVE_S` (a frozen page releases the stick).
    """

    def __init__(self, client: viser.ClientHandle, on_kill: Callable[[], None]) -> None:
        self.client = client
        self.target = (0.0, 0.0)       # what the pointer or keys ask for
        self.out = (0.0, 0.0)          # what is sent: the target, rate limited
        self.dragging = False
        self.key_until = 0.0
        self.page_alive = -math.inf    # monotonic time the page last proved it runs
        self._last_cmd = -math.inf
        self._grab: tuple[float, float] | None = None
        self._lock = threading.Lock()
        self._radius = 0.13
        self._size = (1280.0, 800.0)
        self._radius_m = 0.0
        scene = client.scene
        self.frame = scene.add_frame("/pilot", show_axes=False)
        self.pad = scene.add_cylinder("/pilot/pad", radius=1.0, height=0.002, color=(40, 44, 52), opacity=0.55,
                                      cast_shadow=False, receive_shadow=False)
        self.ring = scene.add_cylinder("/pilot/deadzone", radius=0.1, height=0.003, color=(90, 96, 110),
                                       cast_shadow=False, receive_shadow=False, position=(0, 0, 0.0005))
        self.knob = scene.add_cylinder("/pilot/knob", radius=0.3, height=0.004, color=(235, 130, 40),
                                       cast_shadow=False, receive_shadow=False, position=(0, 0, 0.001))
        self.label = scene.add_label("/pilot/label", LABEL_KEYS,
                                     position=(-1.0, -1.25, 0.0))
        for node in (self.pad, self.ring, self.knob):
            node.on_drag(self._on_drag)
        client.camera.on_update(lambda _: self.place())
        self._commands = []
        for key, axes in KEYS.items():
            cmd = client.gui.add_command(f"stick {key}", hotkey=key)  # type: ignore[arg-type]
            cmd.on_trigger(lambda _, a=axes: self._on_key(a))
            self._commands.append(cmd)
        kill = client.gui.add_command("KILL", description="motors off, latched until Arm", hotkey="space")
        kill.on_trigger(lambda _: on_kill())
        self._commands.append(kill)

    # --- placement (camera thread: only sets properties) ---------------------------------
    def place(self) -> None:
        if self.dragging:
            return                      # the view does not move under a held stick
        cam = self.client.camera
        try:
            w, h = float(cam.image_width), float(cam.image_height)
        except AssertionError:          # no camera message from the page yet
            return
        place = pad_place(w / max(h, 1.0))
        pos, wxyz, radius = pad_pose(cam.position, cam.look_at, cam.up_direction, cam.fov, w / max(h, 1.0), place)
        self._radius, self._size = place.radius, (w, h)
        with self.client.atomic():
            self.frame.position, self.frame.wxyz = pos, wxyz
            for node in (self.pad, self.ring, self.knob):
                node.scale = (radius, radius, 1.0)
            # under the pad where there is room; above it on a phone (the panel's edge is below)
            self.label.position = (-radius, -1.2 * radius if w >= h else 1.6 * radius, 0.0)
            text = LABEL_KEYS if w >= h else LABEL_TOUCH            # a phone has no keys
            if self.label.text != text:
                self.label.text = text
        self._radius_m = radius

    # --- input (viser threads: only set state) ----------------------------------------
    def _on_drag(self, ev: viser.SceneNodeDragEvent) -> None:
        with self._lock:
            if ev.phase == "end":
                self.dragging, self.target, self._grab = False, (0.0, 0.0), None
            else:
                if ev.phase == "start" or self._grab is None:
                    self._grab = ev.start_screen_pos     # fixed: the knob moves under the pointer
                self.dragging = True
                self.target = deflection(self._grab, ev.end_screen_pos, *self._size, self._radius)
            self.page_alive = time.monotonic()

    def _on_key(self, axes: tuple[float, float]) -> None:
        with self._lock:
            now = time.monotonic()
            x, y = self.target if now < self.key_until and not self.dragging else (0.0, 0.0)
            self.target = (axes[0] or x, axes[1] or y)
            self.key_until = now + KEY_HOLD_S
            self.page_alive = now

    def alive(self) -> None:
        """The page answered a heartbeat request."""
        self.page_alive = time.monotonic()

    @property
    def wants_hold(self) -> bool:
        return self.dragging or time.monotonic() < self.key_until

    def release(self) -> None:
        with self._lock:
            self.dragging, self.key_until, self.target, self.out = False, 0.0, (0.0, 0.0), (0.0, 0.0)

    def command(self, now: float) -> tuple[float, float, bool]:
        """The next message: rate-limited axes and whether the stick counts as held."""
        with self._lock:
            active = self.dragging or now < self.key_until
            if not active:
                self.target = (0.0, 0.0)
            if not active or now - self.page_alive > ALIVE_S:
                self.out = (0.0, 0.0)                 # released, or the page stopped answering
                held = False
            else:
                dt = min(max(now - self._last_cmd, 0.0), 0.05)
                self.out = slew(self.out, self.target, MAX_RATE * dt)
                held = True
            self._last_cmd = now
            out = self.out
        return out[0], out[1], held

    def show(self) -> None:
        """Move the drawn knob to the sent deflection (frame thread)."""
        x, y = self.out
        self.knob.position = (x * self._radius_m, -y * self._radius_m, 0.001)

    def remove(self) -> None:
        for node in (self.pad, self.ring, self.knob, self.label, self.frame):
            node.remove()
        for cmd in self._commands:
            cmd.remove()
