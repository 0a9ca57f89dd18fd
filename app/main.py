"""``helilab ui``: the web console process (composition root of the app)."""

from __future__ import annotations

import logging
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import viser

from app import origin
from app.console import ClientConsole
from app.link import RigLink
from app.live_view import LiveView
from app.plots import WINDOW_POINTS, plot_data
from backend.bus.keys import rig_key
from backend.bus.session import open_session
from backend.cli.common import set_from_handler
from plant.params import load_rig

log = logging.getLogger(__name__)

FRAME_HZ = 30.0
JOYSTICK_HZ = 100.0
HEARTBEAT_S = 0.2


def run_ui(rig_file: str, rig: str | None, connect: list[str], listen: list[str], host: str, port: int,
           stop: threading.Event | None = None, auth: tuple[str, str] | None = None,
           public_origins: tuple[str, ...] = (), replay: bool = False) -> int:
    """Serve the console for ``rig`` (default: the rig file's name) until SIGINT/SIGTERM or ``stop``.

    ``auth`` signs the console in to the lab's router; ``public_origins`` are the addresses a
    reverse proxy serves it under; ``replay``: the rig is a replay, so no browser gets motor controls.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: set_from_handler(stop))
    prm = load_rig(rig_file)
    rig = rig or rig_key(prm.name)
    with open_session("client" if not listen else "peer", listen, connect, auth) as session:
        link = RigLink(session, rig)
        origin.install(origin.allowed_origins(host, port, public_origins))
        server = viser.ViserServer(host=host, port=port, label=f"helilab · {rig}", verbose=False)
        server.gui.configure_theme(control_width="large", dark_mode=False)
        view = LiveView(server, prm, rig)
        pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="helilab-ui")
        consoles: dict[int, ClientConsole] = {}
        lock = threading.Lock()

        def on_connect(client: viser.ClientHandle) -> None:
            console = ClientConsole(client, link, pool, replay=replay or link.is_replay)
            with lock:
                consoles[client.client_id] = console
            threading.Thread(target=_prove_alive, args=(console, stop), daemon=True,
                             name=f"helilab-alive-{client.client_id}").start()

        def on_disconnect(client: viser.ClientHandle) -> None:
            with lock:
                console = consoles.pop(client.client_id, None)
            if console is not None:
                console.closed = True
            if console is not None and console.held and not link.is_replay:
                link.joystick(0.0, 0.0, False)

        def on_config_changed(change: dict) -> None:   # a Zenoh thread: hand the work to the pool
            with lock:
                current = list(consoles.values())
            for console in current:
                pool.submit(console.follow, change)

        link.on_config_changed.append(on_config_changed)
        server.on_client_connect(on_connect)
        server.on_client_disconnect(on_disconnect)
        sender = threading.Thread(target=_joystick_sender, args=(link, consoles, lock, stop), daemon=True)
        sender.start()
        log.info("console for rig %r at http://%s:%d", rig, host, server.get_port())
        try:
            last = time.monotonic()
            frame = 0
            while not stop.is_set():
                now = time.monotonic()
                view.update(link, now - last)
                last = now
                frame += 1
                with lock:
                    current = list(consoles.values())
                for console in current:
                    if console.stick is not None:
                        console.stick.show()
                if view.plots_due():
                    _send_plots(link, current)
                if frame % 6 == 0:
                    status = view.status_html(link)
                    for console in current:
                        console.refresh(status)
                stop.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - now)))
        finally:
            stop.set()
            sender.join(1.0)
            pool.shutdown(wait=False, cancel_futures=True)
            server.stop()
            link.close()
    return 0


def _send_plots(link: RigLink, consoles: list[ClientConsole]) -> None:
    """One frame of plots to every browser; the window is computed once per window length."""
    mode = link.latest.mode if link.latest is not None else "lqr_i"
    cache: dict[float, list] = {}
    for console in consoles:
        win = float(console.plots.window.value)
        if win not in cache:
            rows = link.buffer.window(win, max_points=WINDOW_POINTS)
            cache[win] = plot_data(rows, mode) if len(rows) > 1 else []
        if cache[win]:
            with console.client.atomic():
                console.plots.show(cache[win])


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


def _joystick_sender(link: RigLink, consoles: dict, lock: threading.Lock, stop: threading.Event) -> None:
    """100 Hz while a stick is held (and its page alive); a release at once when it stops
    being held; heartbeats (``held: false``) at 5 Hz otherwise, only while a browser is connected."""
    last_beat = 0.0
    was_held = False
    while not stop.wait(1.0 / JOYSTICK_HZ):
        now = time.monotonic()
        with lock:
            sticks = [c.stick for c in consoles.values() if c.stick is not None]
            any_client = bool(consoles)
        if link.is_replay:
            continue                      # a replay rig takes no commands
        held = None
        for stick in sticks:
            x, y, h = stick.command(now)
            if h:
                held = (x, y)
        if held is not None:
            link.joystick(held[0], held[1], True)
            was_held = True
        elif was_held or (any_client and now - last_beat > HEARTBEAT_S):
            link.joystick(0.0, 0.0, False)
            last_beat, was_held = now, False
