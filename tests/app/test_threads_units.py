"""The console's threads against one in-process viser server, no lab process: the frame loop, pages
connecting, signing out and leaving, plots and configuration changes, all from their own threads
at once, and every page still receives what the console sends it; a page whose messages stopped
flowing is woken, then closed.

asyncio's debug mode is on for the server's loop: a thread that touches the loop's objects (an
``asyncio.Event`` waking its waiters) raises at once, where without it the same touch corrupts
the event now and then (``deque mutated during iteration``) and leaves that page's sender
waiting forever.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from app.web.delivery import CLOSE_S, WAKE_S, Delivery
from app.console.link import RigLink
from app.console.live_view import LiveView
from app.console.main import FRAME_HZ, ConsoleServer, _send_plots, viser_server
from plant.params import HeliParams
from tests.app.conftest import RawPage, wait_until
from tests.app.test_link_units import Bus, feed, tick
from tests.labproc import free_port

STRESS_S = 30.0       # at most: the run ends at its first failure
STEADY_PAGES = 3


class LabBus(Bus):
    """What the whole console asks of a Zenoh session, on no bus: nothing answers, nothing arrives."""

    def declare_subscriber(self, key, callback, **_):
        return super().declare_subscriber(key, callback)

    def liveliness(self):
        return self

    def declare_token(self, key):
        return self

    def put(self, *_, **__) -> None:
        pass

    def get(self, *_, **__) -> list:
        return []

    def undeclare(self) -> None:
        pass


class Failures(logging.Handler):
    """Every error the console logs, and every exception a thread ends with."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.seen: list[str] = []
        self._hook = threading.excepthook

    def emit(self, record: logging.LogRecord) -> None:
        self.seen.append(self.format(record))

    def __enter__(self) -> "Failures":
        self.setFormatter(logging.Formatter("%(name)s: %(message)s"))
        logging.getLogger().addHandler(self)
        threading.excepthook = lambda a: self.seen.append(f"{a.thread.name}: {a.exc_type.__name__}: {a.exc_value}")
        return self

    def __exit__(self, *_: object) -> None:
        logging.getLogger().removeHandler(self)
        threading.excepthook = self._hook


@pytest.fixture()
def served(monkeypatch):
    """A console on a real viser server (asyncio debug mode on its loop), its rig link on no bus."""
    monkeypatch.setenv("PYTHONASYNCIODEBUG", "1")      # read when the server makes its loop
    port = free_port()
    server = viser_server("127.0.0.1", port, "default")
    assert server.get_event_loop().get_debug()
    stop = threading.Event()
    link = RigLink(LabBus(), "default", params=HeliParams())
    pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="helilab-ui")
    cs = ConsoleServer(link, server, LiveView(HeliParams(), "default"), stop, pool=pool, delivery=Delivery(server))
    yield cs, f"http://127.0.0.1:{port}"
    stop.set()
    pool.shutdown(wait=False, cancel_futures=True)
    server.stop()


def _frames(cs: ConsoleServer, until: threading.Event) -> None:
    seq = 0
    while not until.is_set():
        seq += 1
        feed(cs.link, cs.link.keys.telemetry_batch, tick(seq))
        cs.frame(time.monotonic())
        until.wait(0.5 / FRAME_HZ)


def _plots(cs: ConsoleServer, until: threading.Event) -> None:
    while not until.wait(0.01):
        _send_plots(cs.link, [c for c in cs.consoles.all() if not c.closed])


def _configs(cs: ConsoleServer, until: threading.Event) -> None:
    n = 0
    while not until.wait(0.05):
        n += 1
        cs.on_config_changed({"mode": "lqr_i" if n % 2 else "pd", "seq": n})


def _churn(cs: ConsoleServer, url: str, until: threading.Event, failures: list[str]) -> None:
    """Pages that connect, get their console, then sign out (every other one) and leave."""
    n = 0
    while not until.is_set():
        n += 1
        before = {c.client.client_id for c in cs.consoles.all()}
        page = RawPage(url)
        try:
            wait_until(lambda: {c.client.client_id for c in cs.consoles.all()} - before, 60, "a churning page's console")
        except AssertionError as exc:
            failures.append(str(exc))
            until.set()
        mine = [c for c in cs.consoles.all() if c.client.client_id not in before]
        if mine and n % 2:
            cs._leave(mine[0].client)          # signed out: the page stays, its console goes
        page.close()


def _receives(page: RawPage, cs: ConsoleServer) -> bool:
    """A fresh frame reaches ``page``: the status bar (every page's, rewritten) arrives."""
    count = len(page.messages)
    cs.link.last_actor = f"check {time.monotonic()}"
    try:
        wait_until(lambda: len(page.messages) > count, 20, "a page receiving again")
    except AssertionError:
        return False
    return True


def test_the_frame_loop_pages_plots_and_configurations_from_many_threads_leave_every_page_fed(served):
    cs, url = served
    steady = [RawPage(url) for _ in range(STEADY_PAGES)]
    until = threading.Event()
    churned: list[str] = []
    with Failures() as failures:
        wait_until(lambda: cs.consoles.watching() >= STEADY_PAGES, 60, "the steady pages' consoles")
        workers = [threading.Thread(target=_frames, args=(cs, until), name="frames"),
                   *[threading.Thread(target=_plots, args=(cs, until), name=f"plots-{i}") for i in range(2)],
                   threading.Thread(target=_configs, args=(cs, until), name="configs"),
                   *[threading.Thread(target=_churn, args=(cs, url, until, churned), name=f"churn-{i}")
                     for i in range(2)]]
        for w in workers:
            w.start()
        end = time.monotonic() + STRESS_S
        while time.monotonic() < end and not failures.seen and not churned:
            time.sleep(0.2)
        fed = [_receives(page, cs) for page in steady]
        until.set()
        for w in workers:
            w.join(30)
    for page in steady:
        page.close()
    assert failures.seen == [] and churned == [], (failures.seen + churned)[:5]
    assert fed == [True] * STEADY_PAGES


def _stall(cs: ConsoleServer, url: str) -> tuple[RawPage, int, object]:
    """A page whose sender waits on an event set (from another thread) without its waiter woken."""
    page = RawPage(url)
    wait_until(lambda: cs.consoles.watching() == 1, 60, "the page's console")
    console = cs.consoles.all()[0]
    buffer = console.client._websock_connection.get_message_buffer()
    wait_until(lambda: len(buffer.message_event._waiters) == 1, 20, "the page's sender waiting")
    buffer.message_event._value = True          # what a set interrupted in another thread leaves
    return page, console.client.client_id, console


def test_a_page_whose_sender_waits_forever_is_woken(served):
    cs, url = served
    page, cid, console = _stall(cs, url)
    count = len(page.messages)
    console.status.content = "after the stall"
    delivery = cs.delivery
    delivery.check(100.0)
    delivery.check(100.0 + WAKE_S - 0.1)
    assert delivery.woken == 0
    delivery.check(100.0 + WAKE_S)
    assert delivery.woken == 1
    wait_until(lambda: len(page.messages) > count, 20, "the page receiving after its sender was woken")
    page.close()


def test_a_page_still_stuck_after_its_wake_is_closed(served):
    cs, url = served
    page, cid, console = _stall(cs, url)
    buffer = console.client._websock_connection.get_message_buffer()
    buffer.atomic_start()                       # a group never ended: nothing leaves, woken or not
    console.status.content = "never sent"
    delivery = cs.delivery
    for t in (0.0, WAKE_S, CLOSE_S - 0.1):
        delivery.check(t)
    assert delivery.closed == 0
    delivery.check(CLOSE_S)
    assert delivery.closed == 1
    wait_until(lambda: cs.consoles.watching() == 0, 20, "the stuck page's console gone with its connection")
    page.close()


def test_the_video_thread_outlives_a_failing_update(monkeypatch, caplog):
    from app.console import video

    watch = video.CameraWatch(RigLink(LabBus(), "vidthreads"))
    calls: list[int] = []

    def view(now: float):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("a status the panels could not show")
        return video.CameraView("none", why="no camera on this rig")

    monkeypatch.setattr(watch, "view", view)
    wait_until(lambda: len(calls) >= 3, 20, "the video thread going on after its failure")
    assert "the video panels' update failed" in caplog.text
