"""A lab's parts kept running: a part that stops is reaped at once (no zombie), said in the log and
started again after a pause that doubles with each quick failure and starts afresh after a steady
run; ``helilab up`` brings back a part killed under it."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from backend.launch.supervise import BACKOFF_S, STEADY_S, Supervisor

QUICK_EXIT = [sys.executable, "-c", "import sys; sys.exit(3)"]


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def state_of(pid: int) -> str | None:
    """A process's state letter (Z: a zombie), or None once it is gone (reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return None


def exited(proc: subprocess.Popen) -> None:
    """Until ``proc`` has exited, without reaping it (the supervisor's poll is what reaps)."""
    deadline = time.monotonic() + 30
    while state_of(proc.pid) not in ("Z", None):
        assert time.monotonic() < deadline, "the child did not exit"
        time.sleep(0.02)


def test_a_part_that_stops_is_reaped_said_and_started_again_after_a_doubling_pause(caplog):
    clock = Clock()
    sup = Supervisor(clock=clock)
    caplog.set_level(logging.INFO, logger="backend.cli")
    child = sup.start("camera", QUICK_EXIT)
    pauses = []
    for _ in range(3):
        first = child.proc
        exited(first)
        sup.check()
        assert state_of(first.pid) is None and first.returncode == 3        # reaped: no zombie left
        pauses.append(child.due - clock.now)
        clock.now = child.due - 0.01
        sup.check()
        assert child.proc is first                                         # not before its pause
        clock.now = child.due
        sup.check()
        assert child.proc is not first
    assert pauses == list(BACKOFF_S[:3]) and child.restarts == 3 and child.exits == [3, 3, 3]
    assert caplog.text.count("a part stopped: camera (exit code 3); it starts again in") == 3
    assert "camera started again (restart 3" in caplog.text
    exited(child.proc)
    clock.now += STEADY_S                                                  # it ran steadily: pauses afresh
    sup.check()
    assert child.due - clock.now == BACKOFF_S[0]
    assert state_of(child.proc.pid) is None


def test_the_parts_are_stopped_in_their_order_with_the_ones_put_before_the_last():
    sup = Supervisor(spawn=lambda argv, env: argv)
    for name in ("router", "backend", "console"):
        sup.start(name, [name])
    sup.start("camera", ["camera"], at=-1)
    assert [c.name for c in sup.children] == ["router", "backend", "camera", "console"]


def _children(pid: int) -> dict[int, str]:
    """``pid``'s child processes: pid -> command line."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        for c in (task / "children").read_text().split():
            try:
                out[int(c)] = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except FileNotFoundError:
                pass
    return out


def test_helilab_up_starts_a_killed_camera_again_and_leaves_no_zombie(bus_tier):
    from tests.labproc import Output, helilab, reserve_port, stop, wait_for

    up = helilab("up", "--port", str(reserve_port()), "--listen", f"tcp/127.0.0.1:{reserve_port()}",
                 "--foxglove-port", str(reserve_port()), "--camera", "test", "--camera-port", str(reserve_port()))
    out = Output(up)
    try:
        out.until(lambda ls: any("the lab is ready" in ln for ln in ls), 120, "the lab is ready")
        camera = [pid for pid, cmd in _children(up.pid).items() if " camera " in cmd]
        assert len(camera) == 1, _children(up.pid)
        os.kill(camera[0], signal.SIGKILL)       # it may not have said where it serves yet
        out.until(lambda ls: any("camera started again (restart 1" in ln for ln in ls), 60, "the restart")
        restart = next(i for i, ln in enumerate(out.lines) if "camera started again (restart 1" in ln)
        assert any(f"a part stopped: camera (exit code {-signal.SIGKILL})" in ln for ln in out.lines), out.text()[-4000:]
        out.until(lambda ls: any("helilab camera: camera of rig" in ln for ln in ls[restart:]), 60,
                  "the new camera serving")
        assert state_of(camera[0]) is None                                  # reaped, not <defunct>
        wait_for(lambda: [p for p, cmd in _children(up.pid).items() if " camera " in cmd and p != camera[0]], 30,
                 "the new camera process")               # its command line shows once it has started
        now = _children(up.pid)
        assert not [pid for pid in now if state_of(pid) == "Z"], now
    finally:
        rest = stop(up, timeout=60)
    said = out.text() + rest
    assert up.returncode == 0 and "Traceback" not in said, said[max(0, said.find("Traceback") - 2000):][:5000]
