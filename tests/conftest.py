import contextlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from typing import NamedTuple

import pytest

from backend.control.config import load_config
from plant.params import load_rig

# the whole run, in this process and the ones it starts, keeps its lab data (database, keys) in a
# folder of its own: never the user's ~/.local/share/helilab nor a $HELILAB_DATA set outside
os.environ["HELILAB_DATA"] = tempfile.mkdtemp(prefix="helilab-test-data-")
os.environ["HELILAB_DESIGN_CACHE"] = tempfile.mkdtemp(prefix="helilab-test-designs-")   # backends' start designs


@pytest.fixture(scope="session")
def rig():
    return load_rig("default")


@pytest.fixture(scope="session")
def lab_config():
    return load_config()


@pytest.fixture(scope="session")
def default_design(rig):
    """``design_lab(rig, LabConfig())``, designed once for the run; its arrays are read-only, so a
    test that changed them would fail rather than change the next test's design."""
    import dataclasses

    import numpy as np

    from backend.control.config import LabConfig
    from backend.control.designs import design_lab

    def read_only(obj):
        if isinstance(obj, np.ndarray):
            obj.flags.writeable = False
        elif isinstance(obj, dict):
            for v in obj.values():
                read_only(v)
        elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                read_only(getattr(obj, f.name))
        return obj

    return read_only(design_lab(rig, LabConfig()))


# -- the tiers (tests/tiers.py): unit, bus, browser, read from the fixtures a test uses --------

from tests import tiers  # noqa: E402


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        item.add_marker(getattr(pytest.mark, tiers.tier_of(getattr(item, "fixturenames", ()))))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    if report.when == "call":
        item._failed_in_call = report.failed          # type: ignore[attr-defined]
    if report.failed:          # a lab a failing test used: what its parts logged last, in the report
        for name, value in getattr(item, "funcargs", {}).items():
            tail = getattr(value, "log_tail", None)
            if callable(tail):
                with contextlib.suppress(Exception):
                    report.sections.append((f"what the lab of {name} logged last", tail()))
    return report


@pytest.fixture(scope="session")
def bus_tier() -> None:
    """Requested by every fixture (or test) that starts lab processes: marks its tests ``bus``."""


@pytest.fixture(scope="session")
def browser_tier(bus_tier: None) -> str:
    """Requested by every browser fixture: marks its tests ``browser``; no Chromium fails them
    (only them) with what to install. Returns Chromium's path."""
    path = os.environ.get("HELILAB_CHROMIUM") or tiers.shutil.which("chromium") or "/usr/bin/chromium"
    if not os.path.exists(path):
        pytest.fail(f"no Chromium at {path}: install Debian's chromium package (.ci/run installs it)",
                    pytrace=False)
    return path


@pytest.fixture(autouse=True)
def _unit_tests_start_no_lab(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A unit-tier test that starts a helilab process fails, saying which fixture to request."""
    if tiers.tier_of(request.fixturenames) != "unit":
        yield
        return
    tiers.REFUSED.clear()
    monkeypatch.setattr(tiers.subprocess, "Popen", tiers._UnitPopen)
    yield
    refused, tiers.REFUSED[:] = list(tiers.REFUSED), []
    if refused and not getattr(request.node, "_failed_in_call", False):     # else said by the failure
        pytest.fail(f"{tiers.MISTIERED} (refused: {refused[0][:200]})", pytrace=False)


class ZenohPair(NamedTuple):
    """Two Zenoh sessions of this process: a peer listening on a loopback port it keeps, and a
    client connected to it (``endpoint`` is the peer's, for a third in-process session)."""

    peer: object
    client: object
    endpoint: str


@pytest.fixture
def zenoh_pair() -> Iterator[ZenohPair]:
    """A bus between two of the test's own objects, with no router process (unit tier)."""
    from tests.labproc import pair

    with pair() as (listener, client, endpoint):
        yield ZenohPair(listener, client, endpoint)


HOGS = 2      # CPU-busy processes beside the lab in a load test: as many as this machine has cores


@contextlib.contextmanager
def cpu_busy(n: int = HOGS) -> Iterator[list[subprocess.Popen]]:
    """``n`` processes spinning at normal priority for as long as the block runs: a shared lab PC
    or a CI machine under other work, beside the lab a test drives."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield hogs
    finally:
        for h in hogs:
            h.kill()
        for h in hogs:
            h.wait(10)


@pytest.fixture
def cpu_hogs() -> Iterator[list[subprocess.Popen]]:
    """Two CPU-busy processes (:func:`cpu_busy`) for the whole test: flows a class depends on
    (sign-in, join, arm, fly, hand-over, recording, video) request it and must pass so."""
    with cpu_busy() as hogs:
        yield hogs
