"""The video panel: the rig's camera beside the 3D view, and "camera offline" in the status window.

The live picture is the camera service's own player page
(WebRTC, or MJPEG where WebRTC cannot connect) in an ``<iframe>``, opened by a short-lived
signed link (:func:`backend.bus.camera.signed_query`) that the console hands only to its own
browsers and renews every half link life. On a replay rig there is no camera service: the
recorded frames (``camera/image``, replayed in step with the telemetry) are shown as an image.

One :class:`CameraWatch` per rig link follows the camera's liveliness token, status and frames
and updates every browser's :class:`VideoPanel` ten times a second; the panels only set
properties. The camera counts as offline when its token is gone, when its status has not been
heard for :data:`STATUS_TIMEOUT_S` or when it reports no frames, so "no video" shows within 2 s;
"camera offline" is said only of a rig whose camera this console has seen (a rig without one
just has no video).
"""

from __future__ import annotations

import html
import io
import logging
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import zenoh

from backend.bus.camera import TOKEN_TTL_S, Image, decode_image, load_secret, parse_status, signed_query
from backend.bus.messages import MessageError

log = logging.getLogger(__name__)

STATUS_TIMEOUT_S = 1.5
UPDATE_HZ = 10.0
FAILURE_LOG_S = 10.0   # a failing update of the panels is logged at most this often
SMALL_W, LARGE_W = 340, 640
RIGHT_GAP = -410       # [px] the window's right edge this far from the view's: left of the control panel
REPLAY_SIZE = (320, 240)
BADGE = ('<span data-badge="camera offline" style="background:#3c4043;color:#fff;padding:2px 7px;'
         'border-radius:4px;margin:0 4px 4px 0;display:inline-block;font:600 13px sans-serif">CAMERA OFFLINE</span>')


@dataclass(frozen=True)
class CameraView:
    """What a panel should show: ``state`` ``live``, ``replay`` or ``none``, and why there is no video."""

    state: str
    url: str = ""             # the player's base URL (live)
    aspect: float = 4 / 3
    why: str = ""
    frame: int = 0            # replay: which recorded frame


class CameraWatch:
    """The camera of one rig, as the bus tells it (one per link, shared by every browser)."""

    def __init__(self, link: Any) -> None:
        self.link = link
        self.alive = False
        self.status: Any = None
        self.heard = -np.inf
        self.image: Image | None = None
        self.frame_no = 0
        self.seen = False                 # a camera has been on this rig's bus since the console started
        self._rgb: tuple[int, np.ndarray] | None = None
        self.panels: weakref.WeakSet[VideoPanel] = weakref.WeakSet()
        self.lock = threading.Lock()
        try:
            self.secret: bytes | None = load_secret()
            self.secret_error = ""
        except OSError as exc:
            self.secret, self.secret_error = None, f"video unavailable: {exc}"
            log.error("%s", self.secret_error)
        s, k = link.session, link.keys
        self._subs = [s.liveliness().declare_subscriber(k.camera_alive, self._on_alive, history=True),
                      s.declare_subscriber(k.camera_status, self._on_status),
                      s.declare_subscriber(k.camera_image, self._on_image)]
        threading.Thread(target=self._run, name="helilab-video", daemon=True).start()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.alive = sample.kind == zenoh.SampleKind.PUT
        self.seen = self.seen or self.alive

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            self.status = parse_status(sample.payload.to_bytes())
            self.heard = time.monotonic()
        except MessageError as exc:
            self.link.drops.drop(self.link.keys.camera_status, exc)

    def _on_image(self, sample: zenoh.Sample) -> None:
        try:
            img = decode_image(sample.payload.to_bytes())
        except MessageError as exc:
            self.link.drops.drop(self.link.keys.camera_image, exc)
            return
        if img.format == "jpeg":
            with self.lock:               # Zenoh's threads: the count and its image go together
                self.image, self.frame_no = img, self.frame_no + 1

    def _latest(self) -> tuple[Image | None, int]:
        with self.lock:
            return self.image, self.frame_no

    def view(self, now: float) -> CameraView:
        """What every panel shows now."""
        if self.link.is_replay:
            img, no = self._latest()
            return CameraView("replay", frame=no) if img else CameraView("none", why="no recorded video so far")
        st = self.status
        if not self.seen:
            return CameraView("none", why="no camera on this rig (helilab camera starts one)")
        if not self.alive or st is None or now - self.heard > STATUS_TIMEOUT_S:
            return CameraView("none", why="camera offline")
        if st.error or st.fps <= 0:
            return CameraView("none", why=f"camera offline: {st.error or 'no frames'}"[:160])
        if not st.url:
            return CameraView("none", why="the camera serves no player")
        if self.secret is None:
            return CameraView("none", why=self.secret_error)
        return CameraView("live", url=st.url, aspect=st.width / st.height if st.height else 4 / 3)

    def replay_rgb(self) -> np.ndarray | None:
        """The latest recorded frame as RGB, decoded once per frame and scaled to :data:`REPLAY_SIZE`."""
        img, no = self._latest()
        if img is None:
            return None
        if self._rgb is None or self._rgb[0] != no:
            from PIL import Image as PilImage

            try:
                with PilImage.open(io.BytesIO(img.data)) as pil:
                    rgb = np.asarray(pil.convert("RGB").resize(REPLAY_SIZE))
            except (OSError, ValueError) as exc:
                self.link.drops.drop(self.link.keys.camera_image, f"not a JPEG ({exc})")
                return None
            self._rgb = (no, rgb)
        return self._rgb[1]

    def link_for(self, url: str) -> str:
        assert self.secret is not None
        return f"{url}/player?{signed_query(self.secret, self.link.rig)}"

    def _run(self) -> None:
        """Every panel follows the camera, ten times a second, for the console's life: a view that
        fails is logged (at most every ``FAILURE_LOG_S``) and the next one is shown."""
        failed_at = -FAILURE_LOG_S
        while True:
            time.sleep(1.0 / UPDATE_HZ)
            try:
                self._show_all(self.view(time.monotonic()))
            except Exception:                 # noqa: BLE001: the video of every browser hangs on this thread
                if time.monotonic() - failed_at >= FAILURE_LOG_S:
                    failed_at = time.monotonic()
                    log.exception("the video panels' update failed; the next one goes out")

    def _show_all(self, view: CameraView) -> None:
        with self.lock:
            panels = list(self.panels)
        for panel in panels:
            try:
                panel.show(view)
            except Exception as exc:       # a browser that left meanwhile
                log.debug("video panel of a closed browser: %s", exc)
                with self.lock:
                    self.panels.discard(panel)


_watches: dict[int, CameraWatch] = {}
_watches_lock = threading.Lock()


def watch_for(link: Any) -> CameraWatch:
    """The one :class:`CameraWatch` of ``link``."""
    with _watches_lock:
        w = _watches.get(id(link))
        if w is None or w.link is not link:
            w = _watches[id(link)] = CameraWatch(link)
        return w


def no_video(why: str, aspect: float = 4 / 3) -> str:
    return (f'<div data-camera="none" style="aspect-ratio:{aspect:.4f};background:#202124;color:#eee;display:flex;'
            f'align-items:center;justify-content:center;font:600 14px sans-serif;border-radius:6px">'
            f'no video &middot; {html.escape(why)}</div>')


def player(src: str, aspect: float) -> str:
    return (f'<iframe data-camera="live" src="{html.escape(src, quote=True)}" title="rig camera" '
            f'style="width:100%;aspect-ratio:{aspect:.4f};border:0;display:block;border-radius:6px" '
            f'allow="autoplay" referrerpolicy="no-referrer"></iframe>')


class VideoPanel:
    """One browser's video: a floating window (top, left of the control panel; enlarged, at the
    bottom; on a phone, a section of the sheet)
    with Enlarge / Hide, and the "camera offline" badge where it is created (the status window)."""

    def __init__(self, client: viser.ClientHandle, link: Any, phone: bool = False) -> None:
        self.client, self.phone = client, phone
        self.watch = watch_for(link)
        gui = client.gui
        self.badge = gui.add_html("")
        self.window = gui.add_panel(order=-90)
        with self.window.add_tab("Video"):
            self.view = gui.add_html(no_video("connecting"))
            self.image = gui.add_image(np.zeros((REPLAY_SIZE[1], REPLAY_SIZE[0], 3), np.uint8), format="jpeg",
                                       visible=False)
            self.size = gui.add_button("Enlarge", hint="a larger picture")
            self.size.on_click(self._on_size)
            self.hide = gui.add_button("Hide video", hint="stop the video (and its download) in this browser")
            self.hide.on_click(self._on_hide)
        self.large, self.hidden = False, False
        self._shown: dict[str, Any] = {}
        self._signed_at = -np.inf
        if not phone:
            self.window.float(x=RIGHT_GAP, y=12, width=SMALL_W)
        with self.watch.lock:
            self.watch.panels.add(self)

    def _on_size(self, _: viser.GuiEvent) -> None:
        self.large = not self.large
        self.size.label = "Shrink" if self.large else "Enlarge"
        if not self.phone:
            self.window.float(x=RIGHT_GAP, y=-12 if self.large else 12, width=LARGE_W if self.large else SMALL_W)

    def _on_hide(self, _: viser.GuiEvent) -> None:
        self.hidden = not self.hidden
        self.hide.label = "Show video" if self.hidden else "Hide video"
        self._shown.pop("view", None)      # the next update puts the picture back (or takes it away)

    def _set(self, key: str, handle: Any, attr: str, value: Any) -> None:
        if self._shown.get(key) != value:
            self._shown[key] = value
            setattr(handle, attr, value)

    def show(self, view: CameraView) -> None:
        """Follow the camera (the watch's thread, ten times a second)."""
        self._set("badge", self.badge, "content", BADGE if view.why.startswith("camera offline") else "")
        if self.hidden:
            self._set("view", self.view, "content", "")
            self._set("image", self.image, "visible", False)
            self._set("viewvis", self.view, "visible", False)
            return
        self._set("viewvis", self.view, "visible", view.state != "replay")
        self._set("image", self.image, "visible", view.state == "replay")
        if view.state == "replay":
            if self._shown.get("frame") != view.frame:
                rgb = self.watch.replay_rgb()
                if rgb is not None:
                    self._shown["frame"] = view.frame
                    self.image.image = rgb
            return
        if view.state == "none":
            self._set("view", self.view, "content", no_video(view.why, view.aspect))
            return
        now = time.monotonic()
        stale = now - self._signed_at > TOKEN_TTL_S / 2
        if stale or not str(self._shown.get("view", "")).startswith(f'<iframe data-camera="live" src="{view.url}/'):
            self._signed_at = now
            self._set("view", self.view, "content", player(self.watch.link_for(view.url), view.aspect))
