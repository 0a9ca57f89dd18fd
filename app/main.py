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
from backend.bus.keys import rig_key
from backend.bus.session import open_session
from plant.params import load_rig

log = logging.getLogger(__name__)

FRAME_HZ = 30.0
JOYSTICK_HZ = 100.0
HEARTBEAT_S = 0.2


def run_ui(rig_file: str, rig: str | None, connect: list[str], listen: list[str], host: str, port: int,
           stop: threading.Event | None = None, auth: tuple[str, str] | None = None,
           public_origins: tuple[str, ...] = ()) -> int:
    """Serve the console for ``rig`` (default: the rig file's name) until SIGINT/SIGTERM or ``stop``."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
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
            console = ClientConsole(client, link, pool)
            with lock:
                consoles[client.client_id] = console

        def on_disconnect(client: viser.ClientHandle) -> None:
            with lock:
                console = consoles.pop(client.client_id, None)
            if console is not None and console.held:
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
                if frame % 6 == 0:
                    with lock:
                        current = list(consoles.values())
                    for console in current:
                        console.refresh()
                stop.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - now)))
        finally:
            stop.set()
            sender.join(1.0)
            pool.shutdown(wait=False, cancel_futures=True)
            server.stop()
            link.close()
    return 0


def _joystick_sender(link: RigLink, consoles: dict, lock: threading.Lock, stop: threading.Event) -> None:
    """100 Hz while a stick is held; heartbeats otherwise while any browser is connected."""
    last_beat = 0.0
    while not stop.wait(1.0 / JOYSTICK_HZ):
        with lock:
            held = [c for c in consoles.values() if c.held]
            any_client = bool(consoles)
        if link.is_replay:
            continue                      # a replay rig takes no commands
        if held:
            link.joystick(*held[-1].joy, True)
        elif any_client and time.monotonic() - last_beat > HEARTBEAT_S:
            link.joystick(0.0, 0.0, False)
            last_beat = time.monotonic()
