"""A lab host's stop without processes: every backend is told to stop (0 V on the motors) and has
stopped before any console or service is told, and the routers go last; a part that already
ended is sent nothing."""

from __future__ import annotations

import signal
import types

from backend.cli.labhost import _stop_all
from backend.lab.plan import BACKEND, CONSOLE, ROUTER, SERVICE


class Proc:
    """A child process that stops on SIGINT; what it was sent goes to ``said``."""

    def __init__(self, name: str, said: list[tuple[str, str]], ended: bool = False) -> None:
        self.name, self.said, self.returncode = name, said, 0 if ended else None

    def poll(self):
        return self.returncode

    def send_signal(self, sig) -> None:
        assert sig == signal.SIGINT
        self.said.append(("sigint", self.name))
        self.returncode = 0

    def wait(self, timeout=None) -> int:
        self.said.append(("waited", self.name))
        return 0


def test_backends_stop_first_and_the_router_last():
    said: list[tuple[str, str]] = []
    parts = [("router", ROUTER), ("backend1", BACKEND), ("console1", CONSOLE), ("recorder", SERVICE),
             ("backend2", BACKEND), ("camera", SERVICE)]
    procs = [(types.SimpleNamespace(name=n, stage=s), Proc(n, said, ended=n == "camera")) for n, s in parts]
    _stop_all(procs)
    signalled = [n for what, n in said if what == "sigint"]
    assert signalled == ["backend1", "backend2", "console1", "recorder", "router"]      # the camera had ended
    first_other = said.index(("sigint", "console1"))
    assert {("waited", "backend1"), ("waited", "backend2")} <= set(said[:first_other])
    assert said[-2:] == [("sigint", "router"), ("waited", "router")]
