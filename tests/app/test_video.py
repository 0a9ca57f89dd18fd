"""The rig's camera in the console, in Chromium: moving video with the tick read back from
screenshots (glass-to-glass latency against telemetry), Enlarge and Hide, "no video" within 2 s
of the camera's death with the loop flying on, the phone layout, and the replay console playing
recorded video."""

from __future__ import annotations

import io
import signal
import statistics
import time

import numpy as np
import pytest
from PIL import Image

from backend.bus import keys
from backend.camera.barcode import read
from tests.app.conftest import ARTIFACTS, PHONE, open_console, read_lines, wait_until
from tests.app.pilot import pad_on_screen
from tests.labproc import free_port, helilab, stop

LIVE = 'iframe[data-camera="live"]'
NONE = '[data-camera="none"]'
DT = 0.002                     # the loop's period [s] (500 Hz)
RECORDED_FRAMES = 50           # the replay test's recording: 5 s of the camera's recorded frames (10 a second)


class Camera:
    """``helilab camera --source test`` on the lab's router (signed in as the camera, with the
    lab's data folder, where the key of the console's signed links is), on a free port."""

    def __init__(self, lab) -> None:
        self.lab = lab
        self.start()

    def start(self) -> None:
        """Start the service (again, after a kill: on a new port), and wait until it serves its player."""
        lab, self.port = self.lab, free_port()
        self.proc = helilab("camera", "--connect", lab.endpoint, "--lab-config", str(lab.lab_config),
                            "--data", str(lab.data), "--source", "test", "--port", str(self.port))
        self.out: list[str] = []
        read_lines(self.proc, self.out)
        wait_until(lambda: any("player at" in ln for ln in self.out) or self.proc.poll() is not None,
                   timeout=60, what="the camera service")
        assert self.proc.poll() is None, "".join(self.out)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self.proc.wait(10)


@pytest.fixture(scope="module")
def camera(lab):
    cam = Camera(lab)
    yield cam
    cam.close()


def picture(pg):
    """The player's visible picture element (video for WebRTC, img for MJPEG) inside the console."""
    return pg.frame_locator(LIVE).locator("video:visible, img:visible").first


def seq_shown(pg, element=None) -> int | None:
    """The tick in a screenshot of the picture (of the page, clipped to the element: the 3D view
    keeps the page busy, so Playwright's wait for a still element would not end)."""
    box = (element or picture(pg)).bounding_box(timeout=5000)
    if not box or box["width"] < 20:
        return None
    png = pg.screenshot(clip=box, timeout=10000)
    return read(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")))


def arrival(lab, seq: int) -> float | None:
    """When the test's own subscriber heard tick ``seq`` (monotonic s), or None if it did not."""
    for t, tm in reversed(list(lab.client.telemetry)):    # a copy: the subscriber appends meanwhile
        if tm.seq <= seq:
            return t if tm.seq == seq else None
    return None


def latencies(pg, lab, n: int) -> tuple[list[int], list[tuple[float, float]]]:
    """``n`` screenshots of the picture: the ticks they show, and for each the bounds [ms] of its
    glass-to-glass latency: from the tick's arrival on the bus to the start and to the end of the
    screenshot that caught it (the picture was taken somewhere in between)."""
    seqs, bounds = [], []
    for _ in range(n):
        t0 = time.monotonic()
        seq = seq_shown(pg)
        t1 = time.monotonic()
        latest = lab.client.latest().seq
        if seq is not None:
            assert seq <= latest, f"the picture shows tick {seq}, telemetry has only reached {latest}"
            at = arrival(lab, seq)
            seqs.append(seq)
            if at is not None:
                bounds.append(((t0 - at) * 1000, (t1 - at) * 1000))
        pg.wait_for_timeout(150)
    return seqs, bounds


def test_the_console_shows_moving_video_with_the_ticks_of_telemetry(lab, browser, camera):
    pg = open_console(browser, lab.url)
    try:
        pg.locator(LIVE).wait_for(timeout=15000)
        pg.frame_locator(LIVE).locator("body[data-transport=webrtc], body[data-transport=mjpeg]").wait_for(
            timeout=20000)
        wait_until(lambda: seq_shown(pg) is not None, timeout=20, what="a readable tick in the picture")
        seqs, bounds = latencies(pg, lab, 12)
        transport = pg.frame_locator(LIVE).locator("body").get_attribute("data-transport")
        lo, hi = statistics.median(b[0] for b in bounds), statistics.median(b[1] for b in bounds)
        print(f"\nglass-to-glass over {transport}, in the console: median between {lo:.0f} and {hi:.0f} ms "
              f"(n = {len(bounds)}; the screenshot's own time is the spread)")
        assert len(seqs) >= 10, f"only {len(seqs)} of 12 screenshots showed a readable tick"
        assert seqs == sorted(seqs) and len(set(seqs)) >= 8, f"the picture does not move: {seqs}"
        assert len(bounds) >= 8 and hi < 1500, f"glass-to-glass bounds {bounds} ms (loose; the target is in the benchmark)"
        assert pg.locator('[data-badge="camera offline"]').count() == 0
    finally:
        pg.context.close()


def test_the_video_enlarges_and_hides(lab, browser, camera):
    pg = open_console(browser, lab.url)
    try:
        frame = pg.locator(LIVE)
        frame.wait_for(timeout=15000)
        small = frame.bounding_box()["width"]
        pg.get_by_role("button", name="Enlarge").click()
        wait_until(lambda: frame.bounding_box()["width"] > 1.6 * small, timeout=5, what="a larger video")
        pg.get_by_role("button", name="Shrink").click()
        wait_until(lambda: frame.bounding_box()["width"] < 1.2 * small, timeout=5, what="the video back to size")
        pg.get_by_role("button", name="Hide video").click()
        wait_until(lambda: pg.locator(LIVE).count() == 0, timeout=3, what="the video hidden")
        pg.get_by_role("button", name="Show video").click()
        pg.locator(LIVE).wait_for(timeout=5000)
        wait_until(lambda: seq_shown(pg) is not None, timeout=20, what="the picture back")
    finally:
        pg.context.close()


def test_a_phone_gets_the_video_in_its_sheet(lab, browser, camera):
    pg = open_console(browser, lab.url, **PHONE)
    try:
        pg.get_by_text("Video", exact=True).first.tap()
        pg.locator(LIVE).wait_for(timeout=15000)
        pg.locator(LIVE).scroll_into_view_if_needed()          # the section opens at the sheet's end
        wait_until(lambda: seq_shown(pg) is not None, timeout=25, what="a readable tick on the phone")
        box = pg.locator(LIVE).bounding_box()
        assert box["width"] <= PHONE["viewport"]["width"] and box["width"] > 200, box
    finally:
        pg.context.close()


def test_killing_the_camera_shows_no_video_within_2_s_and_the_loop_flies_on(lab, browser, camera):
    pg = open_console(browser, lab.url)
    try:
        pg.locator(LIVE).wait_for(timeout=15000)
        seq0 = lab.client.latest().seq
        t0 = time.monotonic()
        camera.proc.send_signal(signal.SIGKILL)
        pg.locator(NONE).first.wait_for(timeout=4000)
        took = time.monotonic() - t0
        pg.locator('[data-badge="camera offline"]').first.wait_for(timeout=5000)   # the status window too
        print(f"\n'no video' {took:.2f} s after the camera was killed")
        assert took < 2.0, f"'no video' took {took:.2f} s"
        time.sleep(1.0)
        ticks = lab.client.latest().seq - seq0
        span = time.monotonic() - t0
        assert ticks > 0.8 * span / DT, f"the loop slowed while the camera died: {ticks} ticks in {span:.1f} s"
        assert not [e for e in lab.client.events if e.get("event") == "stalled"]
        # a camera started again brings the video back (the module's camera from then on)
        camera.start()
        pg.locator(LIVE).wait_for(timeout=15000)
        wait_until(lambda: pg.locator('[data-badge="camera offline"]').count() == 0, 10, "the camera back online")
    finally:
        pg.context.close()


def test_the_replay_console_plays_the_recorded_video(lab, browser, camera, tmp_path):
    if camera.proc.poll() is not None:             # killed by a test before: this one needs it
        camera.start()
    rec = helilab("record", "--connect", lab.endpoint, "--lab-config", str(lab.lab_config), "--out", str(tmp_path))
    said: list[str] = []
    read_lines(rec, said)
    frames: list[float] = []
    sub = lab.client.session.declare_subscriber(keys.RigKeys("default").camera_image,
                                                lambda s: frames.append(time.monotonic()))
    try:
        wait_until(lambda: any("writing" in ln for ln in said) or rec.poll() is not None, 60, "the recorder writing")
        t0 = time.monotonic()
        # 5 s of the camera's recorded frames (10 a second) once the recorder writes: 50 s at 0.1x
        wait_until(lambda: len([t for t in frames if t >= t0]) >= RECORDED_FRAMES, 30, "5 s of recorded frames")
    finally:
        sub.undeclare()
        rec.send_signal(signal.SIGINT)
        rec.wait(20)
    files = sorted(tmp_path.glob("*.mcap"))
    assert files, "no recording"
    port = free_port()
    proc = helilab("replay", str(files[-1]), "--connect", lab.endpoint, "--lab-config", str(lab.lab_config),
                   "--port", str(port), "--speed", "0.1")
    out: list[str] = []
    read_lines(proc, out)
    try:
        wait_until(lambda: any("replay console at http://" in ln for ln in out), timeout=40, what="the replay console")
        rp = open_console(browser, f"http://127.0.0.1:{port}")
        try:
            rp.get_by_text("REPLAY").first.wait_for(timeout=60000)   # 5 s at 0.1x: 50 s of video
            rp.get_by_role("button", name="Play").click()             # a replay waits at 0 for its viewer
            img = rp.locator("img")

            def shown() -> int | None:
                for i in range(img.count()):
                    el = img.nth(i)
                    if el.is_visible() and (el.bounding_box() or {}).get("width", 0) > 150:
                        return seq_shown(rp, el)
                return None

            seen: list[int] = []
            wait_until(lambda: seen.append(shown() or -1) or len(set(seen) - {-1}) >= 2,
                       timeout=40, what="the recorded video playing in the replay console")
            played = [x for x in seen if x >= 0]
            assert played == sorted(played), f"the recorded frames came out of order: {played}"
            assert rp.locator('[data-badge="camera offline"]').count() == 0
        finally:
            rp.context.close()
    finally:
        stop(proc)


NO_WEBRTC = "RTCPeerConnection.prototype.setRemoteDescription = function () { return Promise.resolve(); };"


def test_after_falling_back_to_mjpeg_the_overlay_follows_the_frames_drawn(lab, browser, camera):
    """Where WebRTC never connects (its answer is never applied, as on a host it cannot reach), the
    player in auto mode falls back to MJPEG after 4 s; its overlay then follows the frames drawn:
    hidden while they come (the picture moving), "no video" within 3 s of the camera stalling,
    hidden again once its frames come back."""
    if camera.proc.poll() is not None:
        camera.start()
    pg = open_console(browser, lab.url)
    try:
        pg.locator(LIVE).wait_for(timeout=15000)
        src = pg.locator(LIVE).get_attribute("src")          # the console's own signed link
    finally:
        pg.context.close()
    ctx = browser.new_context(viewport={"width": 640, "height": 480})
    ctx.add_init_script(NO_WEBRTC)
    page = ctx.new_page()
    body = page.locator("body")

    def frames() -> int:
        return int(body.get_attribute("data-frames") or 0)

    stopped = False
    try:
        page.goto(src)
        page.locator("body[data-transport=mjpeg]").wait_for(timeout=15000)
        wait_until(lambda: frames() > 0, 15, "a frame drawn over MJPEG")
        seen = []
        for _ in range(10):
            seen.append((frames(), body.get_attribute("data-overlay"), seq_shown(page, page.locator("#m"))))
            page.wait_for_timeout(250)
        counts, overlays, seqs = zip(*seen)
        assert set(overlays) == {""}, f"the overlay showed {overlays} while frames were drawn ({counts})"
        assert list(counts) == sorted(counts) and counts[-1] > counts[0], counts
        ticks = [x for x in seqs if x is not None]
        assert len(set(ticks)) >= 4 and ticks == sorted(ticks), f"the picture does not move: {seqs}"
        camera.proc.send_signal(signal.SIGSTOP)               # the camera stalls: no more frames
        stopped, t0 = True, time.monotonic()
        wait_until(lambda: body.get_attribute("data-overlay") == "no video", 6, "'no video' once frames stop")
        took = time.monotonic() - t0
        assert took < 3.0, f"'no video' {took:.1f} s after the last frame"
        assert page.locator("#msg").is_visible()
        n = frames()
        camera.proc.send_signal(signal.SIGCONT)
        stopped = False
        wait_until(lambda: frames() > n and body.get_attribute("data-overlay") == "", 10,
                   "the overlay hidden again with the frames back")
        assert body.get_attribute("data-transport") == "mjpeg" and not page.locator("#msg").is_visible()
    finally:
        if stopped:
            camera.proc.send_signal(signal.SIGCONT)
        ctx.close()


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, data: bytes = b"", kind=None) -> None:
        self.payload, self.kind = _Payload(data), kind


class _Link:
    """What the video panel uses of the console's link, on a session of its own."""

    def __init__(self, session, rig: str) -> None:
        from plant.io.drops import DropCounter

        self.session, self.rig, self.keys = session, rig, keys.RigKeys(rig)
        self.is_replay = False
        self.drops = DropCounter(__import__("logging").getLogger("test"))


@pytest.fixture(scope="module")
def watch():
    import zenoh

    from app.console.video import CameraWatch
    from backend.bus.session import open_session

    with open_session("peer", [f"tcp/127.0.0.1:{free_port()}"]) as s:
        w = CameraWatch(_Link(s, "vidunit"))
        w.zenoh = zenoh
        yield w


def _status(**kw) -> bytes:
    import json

    return json.dumps({"fps": 30, "width": 640, "height": 480, "url": "http://127.0.0.1:8090", "source": "test",
                       "error": ""} | kw).encode()


def test_the_panel_follows_the_camera_states(watch):
    now = time.monotonic()
    assert watch.view(now).why.startswith("no camera on this rig")
    watch._on_alive(_Sample(kind=watch.zenoh.SampleKind.PUT))
    watch._on_status(_Sample(_status()))
    v = watch.view(time.monotonic())
    assert (v.state, v.url) == ("live", "http://127.0.0.1:8090")
    assert watch.view(time.monotonic() + 2.0).why == "camera offline"           # status silent 2 s
    watch._on_status(_Sample(_status(fps=0, error="no camera at /dev/video0")))
    assert watch.view(time.monotonic()).why == "camera offline: no camera at /dev/video0"
    watch._on_status(_Sample(_status()))
    watch._on_alive(_Sample(kind=watch.zenoh.SampleKind.DELETE))                  # the token went
    assert watch.view(time.monotonic()).why == "camera offline"
    watch._on_alive(_Sample(kind=watch.zenoh.SampleKind.PUT))
    assert watch.view(time.monotonic()).state == "live"


@pytest.mark.parametrize("bad", [_status(url='http://x/"><img src=x onerror=alert(1)>'), _status(fps=float("nan")),
                                 b"\xff\xfe", b"[" * 100, _status(url="javascript:alert(1)")])
def test_hostile_camera_messages_change_nothing(watch, bad):
    watch._on_alive(_Sample(kind=watch.zenoh.SampleKind.PUT))
    watch._on_status(_Sample(_status(url="http://127.0.0.1:9999")))
    watch._on_status(_Sample(bad))
    watch._on_image(_Sample(bad))
    v = watch.view(time.monotonic())
    assert (v.state, v.url) == ("live", "http://127.0.0.1:9999")


def test_what_reaches_the_page_is_escaped():
    from app.console.video import no_video, player

    assert "<script>" not in no_video("camera offline: <script>alert(1)</script>")
    html_ = player('http://h/player?rig=a&exp=1&sig="x"', 4 / 3)
    assert '"x"' not in html_ and "&amp;exp=1" in html_


def rig_corners(p: float, e: float, lam: float, only: tuple[str, ...] = ()) -> np.ndarray:
    """Every corner [m] (n x 3, world) of every drawn part (or those named ``only``) of the default
    rig at p, e, λ, as the console's scene draws them (a cylinder as its bounding box, a rotor as
    the disc it sweeps)."""
    from plant.geometry import frame_poses, rig_geometry, rotation
    from plant.params import load_rig

    geo = rig_geometry(load_rig("default"))
    poses = frame_poses(geo, p, e, lam)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) / 2
    out = []
    for label, part in geo.parts.items():
        if only and label not in only:
            continue
        size = np.asarray(part.size)
        if label.endswith("_rotor"):
            size = np.array([size[0], size[0], size[2]])
        r, t = poses[part.frame]
        local = np.asarray(part.centre) + (rotation(*part.turn) @ (signs * size).T).T
        out.append(t + local @ r.T)
    return np.vstack(out)


def project(points: np.ndarray, eye, target, fov_deg: float, view: dict) -> dict:
    """The page box (x0, y0, x1, y1 px) of ``points`` seen by a perspective camera at ``eye``
    looking at ``target`` (z up, vertical field of view ``fov_deg``) drawn into the canvas ``view``."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, (0.0, 0.0, 1.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = points - eye
    z = d @ f
    assert (z > 0).all(), "the rig is behind the camera"
    ty = np.tan(np.radians(fov_deg) / 2)
    aspect = view["width"] / view["height"]
    nx, ny = (d @ r) / (z * ty * aspect), (d @ u) / (z * ty)
    xs, ys = view["x"] + (nx + 1) / 2 * view["width"], view["y"] + (1 - ny) / 2 * view["height"]
    return {"x0": xs.min(), "y0": ys.min(), "x1": xs.max(), "y1": ys.max()}


def overlap(a: dict, b: dict) -> bool:
    return a["x0"] < b["x1"] and b["x0"] < a["x1"] and a["y0"] < b["y1"] and b["y0"] < a["y1"]


BOXES_JS = """() => {
  const box = (el) => { const r = el.getBoundingClientRect();
    return {x0: r.left, y0: r.top, x1: r.right, y1: r.bottom, x: r.left, y: r.top, width: r.width, height: r.height}; };
  const canvases = [...document.querySelectorAll('canvas')].filter((c) => c.getBoundingClientRect().width > 0);
  const view = canvases.reduce((a, c) => a.getBoundingClientRect().width * a.getBoundingClientRect().height
    >= c.getBoundingClientRect().width * c.getBoundingClientRect().height ? a : c);
  let el = document.querySelector('[data-camera]');
  while (el && el !== document.body && !['absolute', 'fixed'].includes(getComputedStyle(el).position)) el = el.parentElement;
  return {view: box(view), video: el && el !== document.body ? box(el) : null,
          visible: !!document.querySelector('[data-camera]') && document.querySelector('[data-camera]').getBoundingClientRect().width > 0};
}"""
VIEW_FOV = 75.0              # [deg] the view's vertical field of view (the toolkit's camera, which the console keeps)
HOVER_POSES = [(p, e, lam) for p in (-0.3, 0.0, 0.3) for e in (-0.15, 0.0, 0.25) for lam in (-0.3, 0.0, 0.3)]


def disc_facing(pose, label: str, eye) -> float:
    """|cos| of the angle between the rotor ``label``'s disc axis at ``pose`` (p, e, λ) and the
    line of sight from ``eye`` to its hub: 0 edge-on, 1 face-on."""
    from plant.geometry import frame_poses, rig_geometry, rotation
    from plant.params import load_rig

    geo = rig_geometry(load_rig("default"))
    part = geo.parts[label]
    r, t = frame_poses(geo, *pose)[part.frame]
    axis = r @ rotation(*part.turn) @ np.array([0.0, 0.0, 1.0])
    sight = t + r @ np.asarray(part.centre) - np.asarray(eye, float)
    return float(abs(axis @ sight) / np.linalg.norm(sight))


def crop(png: bytes, box: dict) -> np.ndarray:
    """The screenshot's RGB pixels (int) inside ``box`` (page px, clipped to the screenshot)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    y0, y1 = max(int(box["y0"]), 0), min(int(box["y1"]) + 1, rgb.shape[0])
    x0, x1 = max(int(box["x0"]), 0), min(int(box["x1"]) + 1, rgb.shape[1])
    return rgb[y0:y1, x0:x1]


def dark_share(png: bytes, box: dict) -> float:
    """The share of the screenshot's pixels inside ``box`` drawn in the rig's dark grey (base, motors)."""
    px = crop(png, box).reshape(-1, 3)
    dark = (px.max(axis=1) < 90) & (px.max(axis=1) - px.min(axis=1) < 30)
    return float(dark.mean()) if len(px) else 0.0


def rig_pixels(png: bytes, box: dict) -> tuple[int, int]:
    """How many of the rotors' orange and blue pixels the screenshot shows inside ``box``."""
    px = crop(png, box)
    r, g, b = (px[..., i] for i in range(3))
    orange = (r > 150) & (r - b > 110) & (g > 50) & (g < r - 40)
    blue = (b > 140) & (b - r > 50) & (g < b - 15)
    return int(orange.sum()), int(blue.sum())


@pytest.mark.parametrize("size", [{"width": 1280, "height": 800}, {"width": 1920, "height": 1080}, "phone"])
def test_the_video_window_leaves_the_hovering_rig_in_view(lab, browser, camera, size):
    """In the default view, the video's window and the rig around hover (the page's camera preset
    projected, the rotors' colours seen where it puts them) never overlap; on a phone the view
    is on top and the video is in the sheet, not over the rig."""
    from app.console.scene import DEFAULT_PRESET, camera_view

    kw = PHONE if size == "phone" else {"viewport": size}
    pg = open_console(browser, lab.url, **kw)
    try:
        if size == "phone":
            pg.get_by_text("Video", exact=True).first.tap()
        pg.locator(LIVE).wait_for(timeout=15000)
        pg.wait_for_timeout(1500)                            # the window placed, the camera set
        boxes = pg.evaluate(BOXES_JS)
        eye, target = camera_view(DEFAULT_PRESET, phone=size == "phone")
        rig = project(np.vstack([rig_corners(*pose) for pose in HOVER_POSES]), eye, target, VIEW_FOV, boxes["view"])
        png = pg.screenshot()
        name = "phone" if size == "phone" else f"{size['width']}x{size['height']}"
        ARTIFACTS.mkdir(exist_ok=True)
        (ARTIFACTS / f"video-layout-{name}.png").write_bytes(png)   # what the page looked like
        print(f"\n{name}: view {boxes['view']}, video {boxes['video']}, rig {rig}")
        view = boxes["view"]
        assert view["x0"] <= rig["x0"] and rig["x1"] <= view["x1"] and view["y0"] <= rig["y0"] \
            and rig["y1"] <= view["y1"], f"the rig is not all in view: {rig} in {view}"
        video = boxes["video"]
        if size == "phone":
            assert video is None or not overlap(video, rig), f"the video's sheet {video} covers the rig {rig}"
            assert rig["y1"] < view["y0"] + view["height"] / 2, f"the rig {rig} is not in the view's top half"
        else:
            assert video is not None and boxes["visible"], boxes
            assert not overlap(video, rig), f"the video window {video} covers the rig {rig}"
        cx, cy, r = pad_on_screen(pg)                        # nor does the stick's pad
        assert not overlap({"x0": cx - r, "x1": cx + r, "y0": cy - r, "y1": cy + r}, rig), f"the pad covers the rig {rig}"
        # the projection is the page's: the base's dark is where it puts the base, and each rotor's
        # colour where it puts that rotor now, unless the page's camera sees its disc edge-on (the
        # rig's heading is where earlier flights left it); on a busy machine the page draws the pose
        # it was sent a few frames late: look again
        base = dark_share(png, project(rig_corners(0.0, 0.0, 0.0, only=("base",)), eye, target, VIEW_FOV, view))
        assert base > 0.25, f"the base is not where the projection puts it ({base:.0%} of its box dark)"
        deadline = time.monotonic() + 10.0
        while True:
            now = lab.client.latest().y[:3]
            seen = [(i, label) for i, label in enumerate(("front_rotor", "back_rotor"))
                    if disc_facing(now, label, eye) > 0.35]
            px = {label: rig_pixels(png, project(rig_corners(*now, only=(label,)), eye, target, VIEW_FOV, view))[i]
                  for i, label in seen}
            if all(n > 10 for n in px.values()) or time.monotonic() > deadline:
                break
            pg.wait_for_timeout(500)
            png = pg.screenshot()
        assert all(n > 10 for n in px.values()), f"the rotors are not where the projection puts them ({px} px)"
    finally:
        pg.context.close()
