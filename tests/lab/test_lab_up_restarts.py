"""``helilab lab up``: a part of the lab that is killed comes back by itself, reaped (no zombie), and
the log says so."""

from __future__ import annotations

import os
import signal

from tests.labproc import helilab, reserve_port, reserve_ports, stop, wait_for
from tests.launch.test_supervise import _children, state_of


def test_a_killed_console_of_lab_up_starts_again_and_leaves_no_zombie(tmp_path, bus_tier):
    port = reserve_ports(3)[0]                     # the rig's console, then the replay slots
    proc = helilab("lab", "up", "--rigs", "1", "--data", str(tmp_path), "--listen", f"tcp/127.0.0.1:{reserve_port()}",
                   "--console-port", str(port), "--lobby-port", str(reserve_port()))
    lines: list[str] = []
    try:
        while not any("the lab is ready" in ln for ln in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines[-40:])
            lines.append(line)
        consoles = [pid for pid, cmd in _children(proc.pid).items() if _console(cmd, port)]
        assert len(consoles) == 1, _children(proc.pid)
        os.kill(consoles[0], signal.SIGKILL)
        while not any("started again (restart 1" in ln for ln in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines[-40:])
            lines.append(line)
        assert any("a part stopped: console" in ln and f"(exit code {-signal.SIGKILL})" in ln for ln in lines), \
            "".join(lines[-40:])
        assert state_of(consoles[0]) is None                                   # reaped, not <defunct>
        wait_for(lambda: [p for p, cmd in _children(proc.pid).items() if _console(cmd, port) and p != consoles[0]],
                 30, "the new console process")
        while sum("console for rig" in ln for ln in lines) < 2:    # the new one serves
            line = proc.stdout.readline()
            assert line, "".join(lines[-40:])
            lines.append(line)
        assert not [p for p in _children(proc.pid) if state_of(p) == "Z"], _children(proc.pid)
    finally:
        text = stop(proc, timeout=60)
    assert "Traceback" not in "".join(lines) + text, ("".join(lines) + text)[-4000:]


def _console(cmd: str, port: int) -> bool:
    """The command line of the rig's console (``helilab ui``, which becomes ``python -m app.console``)."""
    return (" ui " in cmd or "-m app.console " in cmd) and f"--port {port} " in cmd + " "
