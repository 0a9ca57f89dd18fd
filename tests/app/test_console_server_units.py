"""The console process's frames and browsers without a browser or real time: a frame poses every
open console, plots every sixth, refreshes the status bar every sixth, tells the lease authority of
the operator's browsers every few seconds and stops an idle console; a frame that fails is logged
once and the next one runs; a page that connects gets a console, one that leaves has its stick
released, and an applied configuration reaches every console."""

from __future__ import annotations

import contextlib
import threading
import types

import pytest

from app.console.live_view import PLOT_EVERY, LiveView
from app.console.link import RigLink
from app.console.main import BROWSERS_EVERY_S, FRAME_HZ, STATUS_EVERY, ConsoleServer
from app.web.watchers import IdleClock
from plant.params import HeliParams
from tests.app.test_link_units import Bus, feed, tick


class Server:
    """The part of a viser server the console uses: its connect and disconnect callbacks."""

    def __init__(self) -> None:
        self.connect = self.disconnect = None
        self.stopped = False

    def on_client_connect(self, fn) -> None:
        self.connect = fn

    def on_client_disconnect(self, fn) -> None:
        self.disconnect = fn

    def stop(self) -> None:
        self.stopped = True


class Now:
    """A pool that runs what it is given at once."""

    def submit(self, fn, *args, **kw):
        fn(*args, **kw)

    def shutdown(self, **_) -> None:
        pass


class Scene:
    def __init__(self) -> None:
        self.poses: list = []

    def apply(self, pose) -> None:
        self.poses.append(pose)


class Window:
    value = 10.0


class Plots:
    def __init__(self) -> None:
        self.window, self.shown = Window(), []

    def show(self, data) -> None:
        self.shown.append(data)


class Stick:
    wants_hold = True


class Page:
    """A browser's console as the frames and the joystick see it."""

    def __init__(self, client, link, pool, replay=False, sign_out=None) -> None:
        self.client, self.link, self.account = client, link, link.account
        self.who, self.closed, self.replay = f"browser {client.client_id}", False, replay
        self.scene, self.plots, self.stick = Scene(), Plots(), None
        self.refreshed: list[str] = []
        self.followed: list[dict] = []

    @property
    def held(self) -> bool:
        return self.stick is not None and self.stick.wants_hold

    def refresh(self, status: str) -> None:
        self.refreshed.append(status)

    def follow(self, change: dict) -> None:
        self.followed.append(change)

    def close(self) -> None:
        self.closed = True


def client(n: int):
    return types.SimpleNamespace(client_id=n, atomic=contextlib.nullcontext)


@pytest.fixture()
def stop():
    event = threading.Event()
    yield event
    event.set()                            # ends each page's proving-alive thread


def console_server(stop, **kw) -> tuple[ConsoleServer, RigLink, Server]:
    link, server = RigLink(Bus(), "default", params=HeliParams()), Server()
    cs = ConsoleServer(link, server, LiveView(HeliParams(), "default"), stop, pool=Now(), make_console=Page, **kw)
    return cs, link, server


def test_each_frame_poses_every_open_console_and_every_sixth_plots_and_refreshes(stop):
    cs, link, server = console_server(stop)
    for seq in range(1, 50):
        feed(link, link.keys.telemetry_batch, tick(seq))
    server.connect(client(1))
    server.connect(client(2))
    one, two = cs.consoles.all()
    two.closed = True                      # signed out while the frame began: nothing more for it
    for i in range(STATUS_EVERY - 1):
        cs.frame(100.0 + i / FRAME_HZ)
    assert len(one.scene.poses) == STATUS_EVERY - 1 and one.refreshed == [] and one.plots.shown == []
    cs.frame(101.0)
    assert len(one.scene.poses) == STATUS_EVERY and one.scene.poses[-1] is not None
    assert len(one.refreshed) == 1 and "rig default" in one.refreshed[0]
    assert len(one.plots.shown) == STATUS_EVERY // PLOT_EVERY and one.plots.shown[0]
    assert two.scene.poses == [] and two.refreshed == [] and two.plots.shown == []


def test_the_operators_browsers_are_reported_every_few_seconds(stop):
    cs, link, server = console_server(stop)
    reported = []
    link.lease = {"state": "leased", "operator": "ann", "queue": [], "epoch": 1}
    server.connect(client(1))
    page = cs.consoles.all()[0]
    page.account = types.SimpleNamespace(name="ann", token="tok")        # as if ann had signed in
    page.link = types.SimpleNamespace(report=lambda do, body: reported.append((do, body)))
    every = int(FRAME_HZ) * BROWSERS_EVERY_S
    for i in range(every - 1):
        cs.frame(float(i))
    assert reported == []
    cs.frame(float(every))
    assert reported == [("browsers", {"count": 1, "source": cs.consoles.source, "seq": 1})]


def test_an_idle_console_stops_and_a_watched_one_does_not(stop):
    cs, _, server = console_server(stop, idle=IdleClock(10.0, now=0.0))
    cs.frame(9.0)
    assert not stop.is_set()
    server.connect(client(1))
    cs.frame(30.0)                         # watched: the clock starts again
    assert not stop.is_set()
    server.disconnect(client(1))
    cs.frame(39.0)
    assert not stop.is_set()
    cs.frame(40.0)
    assert stop.is_set()


def test_a_frame_that_fails_is_logged_at_most_every_few_seconds_and_the_next_one_runs(stop, caplog, monkeypatch):
    cs, link, server = console_server(stop)
    feed(link, link.keys.telemetry_batch, tick(1))
    server.connect(client(1))
    page = cs.consoles.all()[0]
    real = cs.view.update
    monkeypatch.setattr(cs.view, "update", lambda *a: 1 / 0)
    cs.frame(100.0)
    cs.frame(101.0)                        # within 5 s of the first: not logged again
    assert caplog.text.count("a frame failed; the console goes on") == 1
    monkeypatch.setattr(cs.view, "update", real)
    cs.frame(102.0)
    assert len(page.scene.poses) == 1 and page.scene.poses[0] is not None and not stop.is_set()
    monkeypatch.setattr(cs.view, "update", lambda *a: 1 / 0)
    cs.frame(106.0)
    assert caplog.text.count("a frame failed; the console goes on") == 2


def test_a_page_that_leaves_releases_its_stick_and_a_configuration_reaches_every_console(stop):
    cs, link, server = console_server(stop)
    sent = []
    link.joystick = lambda x, y, held, **kw: sent.append((x, y, held))
    for n in (1, 2):
        server.connect(client(n))
    one, two = cs.consoles.all()
    cs.on_config_changed({"mode": "lqr_i"})
    assert one.followed == two.followed == [{"mode": "lqr_i"}]
    one.stick = Stick()
    server.disconnect(client(1))
    assert one.closed and sent == [(0.0, 0.0, False)]
    assert cs.consoles.all() == [two] and cs.consoles.watching() == 1
