"""``helilab ui``: the web console process (composition root of the app)."""

from __future__ import annotations

import logging
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import viser

from app.web import origin
from app.console.client import ClientConsole
from app.console.consoles import Consoles
from app.web.delivery import Delivery, install
from app.console.link import RigLink
from app.console.live_view import LiveView
from app.console.plots import WINDOW_POINTS, plot_data
from app.web.roles import Account, ClientLink
from app.web.signin import Gate
from app.web.watchers import IdleClock, may_watch, show_refusal
from backend.bus.keys import REPLAY_PREFIX, rig_key
from backend.bus.session import open_session
from backend.control.modes import DEFAULT
from backend.launch.options import OPEN_CONSOLE, replay_console_host
from backend.launch.processes import set_from_handler
from plant.params import load_rig

log = logging.getLogger(__name__)

FRAME_HZ = 30.0
JOYSTICK_HZ = 100.0
HEARTBEAT_S = 0.2
BROWSERS_EVERY_S = 5
STATUS_EVERY = 6          # frames between status bar refreshes (5 Hz)
FAILURE_LOG_S = 5.0       # a failing frame is logged at most this often


def run_ui(rig_file: str, rig: str | None, connect: list[str], listen: list[str], host: str, port: int,
           stop: threading.Event | None = None, auth: tuple[str, str] | None = None,
           public_origins: tuple[str, ...] = (), replay: bool = False, sign_in: bool = False,
           sign_in_at: str | None = None, viewer: str | None = None, idle_exit_s: float | None = None) -> int:
    """Serve the console for ``rig`` (default: the rig file's name) until SIGINT/SIGTERM or ``stop``.

    ``auth`` signs the console in to the lab's router; ``public_origins`` are the addresses a
    reverse proxy serves it under; ``replay``: the rig is a replay, so no browser gets motor controls;
    ``sign_in``: browsers sign in through the lease authority and get their role's controls
    (otherwise every browser gets every control, as on a lab of one); ``sign_in_at``: the lab rig
    whose lease authority signs them in (a replay's; implies ``sign_in``; a replay's console without
    sign-in binds loopback only, whatever ``host`` says); ``viewer``: only this
    user and staff get the console (:mod:`app.watchers`); ``idle_exit_s``: stop once no browser has
    had the console open that long.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: set_from_handler(stop))
    prm = load_rig(rig_file)
    rig = rig or rig_key(prm.name)
    sign_in = sign_in or sign_in_at is not None
    if viewer is not None and not sign_in:
        raise ValueError("a console for one viewer signs its browsers in")
    if replay or rig.startswith(REPLAY_PREFIX):       # without sign-in its every control is anyone's
        bound = replay_console_host(host, sign_in)
        if bound != host:
            log.warning("--host %s set aside: %s", host, OPEN_CONSOLE.format(host=bound))
        host = bound
    with open_session("client" if not listen else "peer", listen, connect, auth) as session:
        link = RigLink(session, rig, params=prm, signin_rig=sign_in_at)
        origin.install(origin.allowed_origins(host, port, public_origins))
        server = viser_server(host, port, rig)
        console = ConsoleServer(link, server, LiveView(prm, rig), stop, replay=replay, sign_in=sign_in,
                                viewer=viewer, idle=IdleClock(idle_exit_s) if idle_exit_s else None,
                                delivery=Delivery(server))
        console.serve(f"http://{host}:{server.get_port()}")
    return 0


def viser_server(host: str, port: int, rig: str) -> viser.ViserServer:
    """The console's viser server on ``host:port``, its message buffers guarded
    (:func:`~app.web.delivery.install`: every handle may change from any thread)."""
    server = viser.ViserServer(host=host, port=port, label=f"helilab · {rig}", verbose=False)
    install(server)
    server.gui.configure_theme(control_width="large", dark_mode=False)
    return server


class ConsoleServer:
    """The console process's browsers and frames: built on a rig ``link``, a viser ``server`` (what
    it uses: ``on_client_connect``, ``on_client_disconnect``, ``stop``) and the shared ``view``;
    :meth:`serve` runs :meth:`frame` at ``FRAME_HZ`` until ``stop`` is set.

    ``replay``: no browser gets motor controls; ``sign_in``: browsers sign in at a :class:`Gate`
    first; ``viewer``: only this user and staff are admitted; ``idle``: stop once nobody has watched
    for its limit; ``pool``: the threads that do the browsers' slow work (default: four);
    ``make_console``: builds one browser's console (:class:`ClientConsole`); ``delivery``: the watch
    on every page's messages, checked once a second (:class:`~app.web.delivery.Delivery`).
    """

    def __init__(self, link: RigLink, server: Any, view: LiveView, stop: threading.Event, *,
                 replay: bool = False, sign_in: bool = False, viewer: str | None = None,
                 idle: IdleClock | None = None, pool: Any = None,
                 make_console: Callable[..., ClientConsole] = ClientConsole, delivery: Delivery | None = None) -> None:
        self.link, self.server, self.view, self.stop = link, server, view, stop
        self.replay, self.sign_in, self.viewer, self.idle = replay, sign_in, viewer, idle
        self.pool = pool if pool is not None else ThreadPoolExecutor(max_workers=4, thread_name_prefix="helilab-ui")
        self.make_console, self.delivery = make_console, delivery
        self.consoles = Consoles(leases=not replay and not link.rig.startswith(REPLAY_PREFIX))
        self.frames = 0
        self._last: float | None = None       # the previous frame's time
        self._failed_at = 0.0                 # when a failing frame was last logged
        link.on_config_changed.append(self.on_config_changed)
        server.on_client_connect(self.on_connect)
        server.on_client_disconnect(self.on_disconnect)

    # --- browsers -------------------------------------------------------------------------
    def on_connect(self, client: viser.ClientHandle) -> None:
        """A page connected: its console at once on an open console, else its sign-in form."""
        self.consoles.connected(client.client_id)
        if not self.sign_in:
            self._enter(client, None, None)
            return
        gate = Gate(client, self.link, self.pool, enter=lambda acc: self._enter(client, acc, gate),
                    leave=lambda: self._leave(client))
        self.consoles.gates[client.client_id] = gate
        gate.start()

    def on_disconnect(self, client: viser.ClientHandle) -> None:
        """A page left: its gate and console go, a stick it held is released."""
        gate = self.consoles.gates.pop(client.client_id, None)
        if gate is not None:
            gate.closed = True
        console = self.consoles.pop(client.client_id, gone=True)
        if console is not None:
            console.closed = True
            if console.held and not self.link.is_replay:
                console.link.joystick(0.0, 0.0, False)
            self.consoles.report_browsers(console)

    def on_config_changed(self, change: dict) -> None:
        """A configuration was applied (a Zenoh thread): every console shows it, on the pool."""
        for console in self.consoles.all():
            self.pool.submit(console.follow, change)

    def _enter(self, client: viser.ClientHandle, account: Account | None, gate: Gate | None) -> None:
        """``client`` signed in as ``account`` (None: an open console): its console, or a refusal."""
        pool, sign_out = self.pool, gate.sign_out if gate else None
        if account is not None and not may_watch(account, self.viewer):
            log.info("%s may not watch %s's replay", account.name, self.viewer)
            self.consoles.refuse(client.client_id, show_refusal(client, account, str(self.viewer), sign_out, pool))
            return
        clink = ClientLink(self.link, account, pool, on_expired=(lambda: pool.submit(gate.expired)) if gate else None)
        console = self.make_console(client, clink, pool, replay=self.replay or self.link.is_replay,
                                    sign_out=sign_out)
        if not self.consoles.add(client.client_id, console):
            console.close()                      # the browser left meanwhile
            return
        threading.Thread(target=_prove_alive, args=(console, self.stop), daemon=True,
                         name=f"helilab-alive-{client.client_id}").start()
        self.consoles.report_browsers(console)

    def _leave(self, client: viser.ClientHandle) -> None:
        """``client`` signed out: its refusal or its console goes (the page stays, at the form)."""
        self.consoles.unrefuse(client.client_id)
        console = self.consoles.pop(client.client_id)
        if console is not None:
            if console.held:
                console.link.joystick(0.0, 0.0, False)
            console.close()
            self.consoles.report_browsers(console, wait=True)   # before a sign-out ends the token

    # --- frames ---------------------------------------------------------------------------
    def frame(self, now: float) -> None:
        """One frame at ``now`` (monotonic seconds): what fails in it is logged (at most every
        ``FAILURE_LOG_S``) and never ends the console, and with it the whole lab."""
        self.frames += 1
        try:
            self._frame_work(now)
        except Exception:               # noqa: BLE001: a frame's fault must not end the console
            if now - self._failed_at > FAILURE_LOG_S:
                log.exception("a frame failed; the console goes on")
                self._failed_at = now
        self._last = now

    def _frame_work(self, now: float) -> None:
        """The pose to every browser, plots when due, the status bar every ``STATUS_EVERY`` frames,
        the browsers to the lease authority every ``BROWSERS_EVERY_S``; stop once idle too long."""
        pose = self.view.update(self.link, now - (self._last if self._last is not None else now))
        current = [c for c in self.consoles.all() if not c.closed]
        for console in current:
            _each(console, "pose", _show_pose, console, pose)
        if self.view.plots_due():
            _send_plots(self.link, current)
        if self.frames % STATUS_EVERY == 0:
            status = self.view.status_html(self.link)
            for console in current:
                _each(console, "refresh", console.refresh, status)
        if self.frames % (int(FRAME_HZ) * BROWSERS_EVERY_S) == 0:
            if not self.link.is_replay:
                self.consoles.report_operator_browsers(self.link.lease)
            elif self.sign_in:
                self.consoles.recheck_sessions(self.link, self.pool)
        if self.delivery is not None and self.frames % int(FRAME_HZ) == 0:
            self.delivery.check(now)
        if self.idle is not None and self.idle.expired(self.consoles.watching(), now):
            log.info("no browser has had the console open for %g s: it stops", self.idle.limit)
            self.stop.set()

    def serve(self, url: str) -> None:
        """Send the joystick and run the frames until ``stop``; then take everything down (the
        server, the pool, the link). ``url``: where the console is served, for the log."""
        sender = threading.Thread(target=_joystick_sender, args=(self.link, self.consoles, self.stop), daemon=True)
        sender.start()
        log.info("console for rig %r at %s%s", self.link.rig, url, " (browsers sign in)" if self.sign_in else "")
        self._last = time.monotonic()
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                self.frame(now)
                self.stop.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - now)))
        finally:
            self.stop.set()
            sender.join(1.0)
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.server.stop()
            self.link.close()


def _show_pose(console: ClientConsole, pose: Any) -> None:
    with console.client.atomic():    # one message group per browser per frame
        if console.scene is not None and pose is not None:
            console.scene.apply(pose)
        stick = console.stick
        if stick is not None:
            stick.show()


def _each(console: ClientConsole, what: str, fn: Callable[..., None], *args: Any) -> None:
    """One browser's part of a frame: what goes wrong there (a page closing meanwhile) is that
    browser's, logged, and never stops the other browsers' frames."""
    try:
        fn(*args)
    except Exception:                       # noqa: BLE001: one page must not end the console
        if not console.closed:
            log.exception("%s of %s failed", what, console.who)


def _send_plots(link: RigLink, consoles: list[ClientConsole]) -> None:
    """One frame of plots to every browser; the window is computed once per window length."""
    mode = link.latest.mode if link.latest is not None else DEFAULT
    cache: dict[float, list] = {}
    for console in consoles:
        if console.closed:                # signed out or gone since the frame began
            continue
        try:
            win = float(console.plots.window.value)
        except Exception:                 # noqa: BLE001: its panel went meanwhile
            continue
        if win not in cache:
            rows = link.buffer.window(win, max_points=WINDOW_POINTS)
            cache[win] = plot_data(rows, mode) if len(rows) > 1 else []
        if cache[win]:
            _each(console, "plots", _show_plots, console, cache[win])


def _show_plots(console: ClientConsole, data: list) -> None:
    with console.client.atomic():
        console.plots.show(data)


def _prove_alive(console: ClientConsole, stop: threading.Event) -> None:
    """While this browser's stick is held, ask its page to answer (a localStorage read) every
    0.1 s, each request in its own thread so a slow answer does not hold back the next; only
    the answers, or the stick's own updates, keep the stick held."""
    def ask(stick) -> None:
        try:
            console.client.local_storage.get_item("helilab-alive", timeout=2.0)
            stick.alive()
        except (TimeoutError, RuntimeError):
            pass                             # no answer (frozen page) or the browser left

    while not stop.is_set() and not console.closed:
        stick = console.stick
        if stick is not None and stick.wants_hold:
            threading.Thread(target=ask, args=(stick,), daemon=True).start()
            stop.wait(0.1)
        else:
            stop.wait(0.05)


def _joystick_sender(link: RigLink, consoles: Consoles, stop: threading.Event) -> None:
    """100 Hz while a stick is held (and its page alive); a release at once when it stops
    being held; heartbeats (``held: false``) at 5 Hz otherwise, only while a browser that may fly
    is connected: a spectator's page keeps no deadman quiet. Each goes out under the sending
    browser's link (its role and the lease's epoch)."""
    last_beat = 0.0
    was_held = None
    while not stop.wait(1.0 / JOYSTICK_HZ):
        now = time.monotonic()
        if link.is_replay:
            continue                      # a replay rig takes no commands
        pilots = [c for c in consoles.all() if c.link.role.flies and not c.closed]
        held = None
        for console in pilots:
            stick = console.stick
            if stick is None:
                continue
            x, y, h = stick.command(now)
            if h:
                held = (console, x, y)
        if held is not None:
            held[0].link.joystick(held[1], held[2], True)
            was_held = held[0]
        elif was_held is not None or (pilots and now - last_beat > HEARTBEAT_S):
            (was_held or pilots[0]).link.joystick(0.0, 0.0, False)
            last_beat, was_held = now, None
