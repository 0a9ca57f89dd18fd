"""The parts of a lab kept running: each a child process, reaped as soon as it stops (never left a
zombie), said in the log, and started again after a pause that doubles with each quick failure
(:data:`BACKOFF_S`), afresh once it has run for :data:`STEADY_S`.

Used by ``helilab up`` and ``helilab lab up``/``node``: a camera, a console or a backend that dies
comes back by itself, the rest of the lab flying on meanwhile.
"""

from __future__ import annotations

import logging
import subprocess
import time
from dataclasses import dataclass, field
from typing import Any, Callable

log = logging.getLogger("backend.cli")

BACKOFF_S = (1.0, 2.0, 4.0, 8.0, 16.0, 30.0)   # the pause before each restart in a row of quick failures
STEADY_S = 60.0                                # a part that ran this long starts its pauses afresh


@dataclass
class Child:
    """One supervised part: its ``name``, command line and environment, what it stands for
    (``tag``: the caller's), its running process, and its restarts."""

    name: str
    argv: list[str]
    env: dict[str, str] | None
    tag: Any = None
    proc: Any = None
    started: float = 0.0
    failures: int = 0                  # quick failures in a row
    restarts: int = 0
    due: float | None = None           # when it starts again (it stopped), else None
    exits: list[int] = field(default_factory=list)


class Supervisor:
    """Starts parts (:meth:`start`) and keeps them running (:meth:`check`, a few times a second);
    ``spawn`` starts a process (``subprocess.Popen``), ``clock`` is monotonic seconds."""

    def __init__(self, spawn: Callable[..., Any] = subprocess.Popen, clock: Callable[[], float] = time.monotonic) -> None:
        self.spawn, self.clock = spawn, clock
        self.children: list[Child] = []

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None, tag: Any = None,
              at: int | None = None) -> Child:
        """Start ``name`` (``at``: its place in the stopping order, default last) and supervise it."""
        child = Child(name, list(argv), env, tag)
        self._run(child)
        self.children.insert(len(self.children) if at is None else at, child)
        return child

    def _run(self, child: Child) -> None:
        child.proc = self.spawn(child.argv, env=child.env)
        child.started, child.due = self.clock(), None

    def check(self) -> None:
        """Reap each part that stopped and say so, and start again each whose pause is over."""
        now = self.clock()
        for child in self.children:
            if child.due is None and child.proc.poll() is not None:       # poll() reaps it
                self._stopped(child, now)
            elif child.due is not None and now >= child.due:
                self._run(child)
                child.restarts += 1
                log.info("%s started again (restart %d, pid %d)", child.name, child.restarts, child.proc.pid)

    def _stopped(self, child: Child, now: float) -> None:
        code = child.proc.returncode
        child.exits.append(code)
        child.failures = 1 if now - child.started >= STEADY_S else child.failures + 1
        pause = BACKOFF_S[min(child.failures, len(BACKOFF_S)) - 1]
        child.due = now + pause
        log.error("a part stopped: %s (exit code %s); it starts again in %.0f s", child.name, code, pause)

    def running(self) -> list[tuple[Any, Any]]:
        """(tag, process) of every part, in starting order (a part waiting to start again: its
        last process, already reaped)."""
        return [(c.tag, c.proc) for c in self.children]
