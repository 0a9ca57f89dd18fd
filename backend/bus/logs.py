"""Logging the one way every helilab process does: ``helilab <command>: message`` on stderr.

One logger per package (``backend.runtime``, ``backend.recording``, ``app`` ...), set up once
per process by :func:`configure_logging` with the ``--log-level`` the command was given.
"""

from __future__ import annotations

import logging
import sys

LEVELS = ("debug", "info", "warning", "error")


class _Formatter(logging.Formatter):
    def __init__(self, command: str) -> None:
        super().__init__()
        self.command = command

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        if record.levelno >= logging.WARNING:
            return f"helilab {self.command}: {record.levelname.lower()} ({record.name}): {msg}"
        return f"helilab {self.command}: {msg}"


class _Stderr(logging.StreamHandler):
    """A handler writing to ``sys.stderr`` as it is when a record comes (as logging's last resort
    does), not to the stream it was when set up: a caller that swaps stderr (a test's capture,
    since closed) never leaves the process logging into a closed file."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):  # noqa: ANN201 (StreamHandler's attribute)
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # noqa: ANN001
        pass


def configure_logging(command: str, level: str = "info") -> None:
    """Send every logger's records to stderr as ``helilab <command>: ...`` from ``level`` up."""
    if level.lower() not in LEVELS:
        raise ValueError(f"log level must be one of {list(LEVELS)}, got {level!r}")
    handler = _Stderr()
    handler.setFormatter(_Formatter(command))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())
    logging.getLogger("zenoh").setLevel(max(logging.WARNING, root.level))
