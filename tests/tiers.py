"""The suite's three tiers, applied from the fixtures a test uses.

- ``unit``: no lab process, no browser: plain functions, in-process objects, in-process Zenoh
  session pairs. ``python -m pytest -m unit`` needs no Chromium, Caddy or node.
- ``bus``: the test starts helilab processes (a router, a backend, ``helilab up``, a command) or needs a tool
  outside Python (Caddy, node). Its fixture requests :func:`bus_tier`, directly or through
  another fixture.
- ``browser``: a person's flow in Debian's Chromium. Its fixture requests ``browser_tier``.

A test's tier is read from ``item.fixturenames`` (the transitive closure of the fixtures it
uses), so a test that uses a lab fixture is a bus test without saying so. A test in the unit tier
that starts a lab process anyway fails with a message saying which fixture to request: the tier
of a test is never a guess.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

TIERS = {
    "unit": "no lab process and no browser (in-process objects and Zenoh sessions)",
    "bus": "starts lab processes or an outside tool (Caddy, node): requests the bus_tier fixture",
    "browser": "drives Debian's Chromium: requests the browser_tier fixture",
}

# what a lab process's command line holds: a unit test starting one of these is mis-tiered
LAB_PROGRAMS = ("backend.cli", "app.console", "app.lobby", "helilab")


def tier_of(fixturenames: tuple[str, ...] | list[str]) -> str:
    names = set(fixturenames)
    if "browser_tier" in names:
        return "browser"
    if "bus_tier" in names:
        return "bus"
    return "unit"


def starts_lab_program(argv: object) -> bool:
    """True if ``argv`` (a Popen's ``args``) starts a helilab process."""
    parts = [argv] if isinstance(argv, (str, bytes, Path)) else list(argv or ())
    text = " ".join(str(p) for p in parts)
    return any(f"-m {p}" in text or text.split(" ", 1)[0].endswith("/" + p) or text.startswith(p + " ")
               for p in LAB_PROGRAMS)


def need_tool(name: str, package: str) -> str:
    """The path of the outside tool ``name``, or this test fails saying what to install."""
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"this test needs {name}: install Debian's {package} package "
                    f"(.ci/run installs it)", pytrace=False)
    return path


MISTIERED = ("a unit-tier test started a lab process: request the bus_tier fixture (or a fixture "
             "that does, such as a lab's) so the test is in the bus tier")

# the lab processes refused in the running unit test: one refused on a thread of the code under test
# (a service exporting in a child) may be swallowed there, so the test fails on this list afterwards
REFUSED: list[str] = []


class _UnitPopen(subprocess.Popen):
    """``subprocess.Popen`` in a unit test: a helilab process is refused, anything else runs."""

    def __init__(self, args, *a, **kw):          # noqa: ANN001 (Popen's own signature)
        if starts_lab_program(args):
            REFUSED.append(" ".join(str(p) for p in ([args] if isinstance(args, (str, bytes, Path)) else args)))
            raise RuntimeError(MISTIERED)
        super().__init__(args, *a, **kw)
