"""The tiers' own rules: the markers pytest knows are the tiers' table, a tier is read from the
fixtures, a unit test cannot start a lab process, and the test helpers' ports cannot be lost."""

from __future__ import annotations

import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import pytest

from tests import tiers
from tests.labproc import listening_ports, reserve_port, router, stop, wait_for

ROOT = Path(__file__).resolve().parent.parent


def test_pyproject_registers_exactly_the_tiers_table():
    opts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert opts["markers"] == [f"{name}: {text}" for name, text in tiers.TIERS.items()]
    assert "--strict-markers" in opts["addopts"].split()


def test_a_tier_is_read_from_the_fixtures():
    assert tiers.tier_of(["tmp_path"]) == "unit"
    assert tiers.tier_of(["lab", "bus_tier"]) == "bus"
    assert tiers.tier_of(["page", "browser_tier", "bus_tier"]) == "browser"


def test_this_test_is_marked_unit(request):
    assert request.node.get_closest_marker("unit") is not None
    assert request.node.get_closest_marker("bus") is None


def test_a_unit_test_cannot_start_a_lab_process_but_may_run_a_plain_one():
    with pytest.raises(RuntimeError, match="request the bus_tier fixture"):
        subprocess.Popen([sys.executable, "-m", "backend.cli", "router"])
    assert tiers.REFUSED and "backend.cli router" in tiers.REFUSED[-1]
    tiers.REFUSED.clear()                   # refused here on purpose: not this test's failure
    assert subprocess.run([sys.executable, "-c", "print(1)"], capture_output=True, text=True).stdout == "1\n"


def test_zenoh_pair_carries_puts_and_queries_both_ways(zenoh_pair):
    got: list[bytes] = []
    sub = zenoh_pair.peer.declare_subscriber("t/put", lambda s: got.append(s.payload.to_bytes()))
    qbl = zenoh_pair.client.declare_queryable("t/q", lambda q: q.reply("t/q", b"answer"))

    def delivered() -> bool:
        zenoh_pair.client.put("t/put", b"x")
        return bool(got)

    wait_for(delivered, 10, "a put from the client to the peer")
    replies = [r.ok.payload.to_bytes() for r in zenoh_pair.peer.get("t/q", timeout=5) if r.ok is not None]
    assert got[0] == b"x" and replies == [b"answer"]
    assert zenoh_pair.endpoint.startswith("tcp/127.0.0.1:") and not zenoh_pair.endpoint.endswith(":0")
    sub.undeclare()
    qbl.undeclare()


def test_reserved_ports_are_distinct_and_outside_the_kernels_own_range():
    ports = [reserve_port() for _ in range(50)]
    low, high = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    assert len(set(ports)) == 50 and not any(low <= p <= high for p in ports)


def test_many_routers_started_at_once_each_get_a_port_of_their_own(bus_tier):
    """Eight routers started together (each on port 0): every one comes up on a port its own
    socket holds, and a client reaches each."""
    from backend.bus.session import open_session

    started: list[tuple[subprocess.Popen, str]] = []
    errors: list[BaseException] = []

    def start() -> None:
        try:
            started.append(router())
        except BaseException as exc:        # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=start) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180)
    try:
        assert not errors, errors
        ports = [int(ep.rsplit(":", 1)[1]) for _, ep in started]
        assert len(started) == 8 and len(set(ports)) == 8
        for proc, ep in started:
            assert int(ep.rsplit(":", 1)[1]) in listening_ports(proc.pid)
            with open_session("client", connect=[ep]) as c:
                assert len(c.info.routers_zid()) == 1
    finally:
        for proc, _ in started:
            stop(proc)
