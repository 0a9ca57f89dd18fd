"""What the loop's in-process tests share: a module's pair of Zenoh sessions, and the loop with
its configuration service on the backend's own bus objects."""

from __future__ import annotations

import pytest

from tests.runtime.inproc import InprocLoop, wait_for, zenoh_pair


@pytest.fixture(scope="module")
def pair():
    with zenoh_pair() as p:
        yield p


@pytest.fixture
def lp(pair, default_design):
    """The loop and the configuration service in this process, on the backend's bus objects."""
    loop = InprocLoop(default_design, *pair, service=True)
    wait_for(lambda: loop.bus.telemetry_log, 20, "the first tick")
    yield loop
    loop.close()
