"""Logging set up by a command writes to stderr as it is when a record comes: a stderr swapped
and closed since (a test's capture, a redirect) never turns later records into logging errors."""

from __future__ import annotations

import io
import logging
import sys

import pytest

from backend.bus.logs import configure_logging


@pytest.fixture
def root_restored():
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    for h in list(root.handlers):
        root.removeHandler(h)
    for h in handlers:
        root.addHandler(h)
    root.setLevel(level)


def test_records_go_to_the_stderr_of_the_moment_not_a_closed_one(root_restored, monkeypatch):
    first = io.StringIO()
    monkeypatch.setattr(sys, "stderr", first)
    configure_logging("test")
    first.close()                                    # the stream at set-up time is gone
    now = io.StringIO()
    monkeypatch.setattr(sys, "stderr", now)
    logging.getLogger("backend.runtime").warning("dropped a payload")
    assert now.getvalue() == "helilab test: warning (backend.runtime): dropped a payload\n"


def test_an_unknown_level_is_refused(root_restored):
    with pytest.raises(ValueError, match="log level"):
        configure_logging("test", "loud")
