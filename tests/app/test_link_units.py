"""The console's rig link without a bus: telemetry only goes forward on a live rig (an older
tick while the rig talks is dropped), a restarted backend is heard again after its silence, a
replay may seek back, and a lease message with a time left that is no number is dropped."""

from __future__ import annotations

import json
import time

import pytest

from app.console.link import RESTART_SILENCE_S, RigLink
from backend.bus.telemetry import pack_telemetry
from backend.control.signals import REFERENCE
from plant.signals import INPUT, OUTPUT, STATE


class Bus:
    """The part of a Zenoh session a RigLink uses at start: it keeps the callbacks by key."""

    def __init__(self) -> None:
        self.callbacks: dict[str, object] = {}

    def declare_publisher(self, key, **_):
        return self

    def declare_subscriber(self, key, callback):
        self.callbacks[str(key)] = callback
        return self


class Sample:
    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr, self.payload = key, self

    def to_bytes(self) -> bytes:
        return self.data


def tick(seq: int) -> bytes:
    return pack_telemetry(seq * 0.002, seq, 0, [0.0] * len(OUTPUT), [0.0] * len(STATE), [0.0] * len(REFERENCE),
                          [0.0] * len(INPUT), "lqr_i", "derivative", False)


def feed(link: RigLink, key: str, data: bytes) -> None:
    s = Sample(key, data)
    s.data = data
    link.session.callbacks[key](s)


@pytest.fixture()
def link():
    return RigLink(Bus(), "default")


def test_a_live_rigs_ticks_only_go_forward(link):
    k = link.keys.telemetry_batch
    for seq in (10, 11, 12):
        feed(link, k, tick(seq))
    feed(link, k, tick(5))                       # spoofed or reordered: dropped, the plots keep theirs
    assert link.latest.seq == 12 and len(link.buffer.window(10.0)) == 3
    feed(link, k, tick(13))
    assert link.latest.seq == 13


def test_a_restarted_backend_is_heard_after_its_silence(link):
    k = link.keys.telemetry_batch
    feed(link, k, tick(500))
    link.last_heard = time.monotonic() - RESTART_SILENCE_S - 0.1    # the rig was silent
    feed(link, k, tick(0))
    assert link.latest.seq == 0


def test_a_batch_is_taken_tick_by_tick_and_a_broken_one_dropped(link):
    k = link.keys.telemetry_batch
    feed(link, k, tick(1) + tick(2) + tick(3))
    assert link.latest.seq == 3 and len(link.buffer.window(10.0)) == 3
    for bad in (tick(4)[:-1], b"", tick(4) * 65):          # a torn message, nothing, too many ticks
        feed(link, k, bad)
    assert link.latest.seq == 3 and link.drops.snapshot()[k] == 3


def test_a_replay_may_seek_back(link):
    link.replay = {"t": 1.0}
    k = link.keys.telemetry_batch
    feed(link, k, tick(500))
    feed(link, k, tick(3))
    assert link.latest.seq == 3 and len(link.buffer.window(10.0)) == 1    # plots afresh


@pytest.mark.parametrize("left", [float("inf"), float("nan"), -1.0, 1e9, "10", True])
def test_a_lease_whose_time_left_is_no_number_of_seconds_is_dropped(link, left):
    key = link.keys.key("access/lease")
    good = {"state": "leased", "operator": "alice", "epoch": 3, "queue": [], "time_left_s": 60.0}
    feed(link, key, json.dumps(good).encode())
    feed(link, key, json.dumps({**good, "epoch": 4, "time_left_s": left}).encode())
    assert link.lease["epoch"] == 3


class _Window:
    def __init__(self, fails: bool) -> None:
        self.fails = fails

    @property
    def value(self) -> float:
        if self.fails:
            raise RuntimeError("the handle was removed")
        return 10.0


class _Plots:
    def __init__(self, window_fails: bool = False, show_fails: bool = False) -> None:
        self.window, self.show_fails, self.shown = _Window(window_fails), show_fails, []

    def show(self, data) -> None:
        if self.show_fails:
            raise RuntimeError("the plot was removed")
        self.shown.append(data)


class _Client:
    def atomic(self):
        import contextlib

        return contextlib.nullcontext()


class _Console:
    def __init__(self, plots: _Plots, closed: bool = False) -> None:
        self.plots, self.closed, self.client, self.who = plots, closed, _Client(), "browser"


@pytest.mark.parametrize("gone", [dict(window_fails=True), dict(show_fails=True), dict(closed=True)])
def test_a_console_signed_out_mid_frame_costs_the_others_no_plots(link, gone):
    """A browser that signs out while a frame is sent (its panel removed on the pool) neither raises
    out of the frame, which would stop the console process and with it the lab, nor keeps the
    other browsers from their plots."""
    from app.console.main import _send_plots

    for seq in range(1, 400):
        feed(link, link.keys.telemetry_batch, tick(seq))
    gone = dict(gone)                       # the parametrized case stays as it is
    closed = gone.pop("closed", False)
    leaving = _Console(_Plots(**gone), closed=closed)
    if closed:
        leaving.plots.show_fails = True
    staying = _Console(_Plots())
    _send_plots(link, [leaving, staying])
    assert len(staying.plots.shown) == 1 and staying.plots.shown[0]
    assert leaving.plots.shown == []


class _Link:
    def __init__(self) -> None:
        self.reports: list[tuple[str, dict]] = []

    def report(self, do: str, body: dict) -> None:
        self.reports.append((do, body))


class _Signed:
    def __init__(self, name: str) -> None:
        import types

        self.account, self.link = types.SimpleNamespace(name=name), _Link()
        self.closed = False


@pytest.mark.parametrize("lease, expected", [
    ({"state": "leased", "operator": "ann", "queue": ["bob"]}, {"ann": 2, "bob": 1}),
    ({"state": "landing", "operator": "ann", "queue": ["bob", "cid"]}, {"bob": 1}),     # nobody flies: the queue
    ({"state": "leased", "operator": "ann", "queue": [{"x": 1}, ["bob"], 7, None, "bob", "bob"]}, {"ann": 2, "bob": 1}),
    ({"state": "leased", "operator": 5, "queue": "bob"}, {}),
])
def test_the_browsers_of_the_operator_and_the_queue_are_reported_again_and_odd_names_are_skipped(lease, expected):
    """The lease authority forgets a presence that is not repeated, so every few seconds the console
    says again how many pages the operator and each queued user have open here; a lease message
    with names of another type neither raises out of the frame nor reports anything for them."""
    from app.console.consoles import Consoles

    consoles = Consoles()
    pages = [_Signed("ann"), _Signed("ann"), _Signed("bob"), _Signed("dan")]
    for i, c in enumerate(pages):
        consoles.connected(i)
        assert consoles.add(i, c)
    consoles.report_operator_browsers(lease)
    said = {c.account.name: body["count"] for c in pages for do, body in c.link.reports if do == "browsers"}
    assert said == expected
    assert sum(len(c.link.reports) for c in pages) == len(expected)        # one report per user
