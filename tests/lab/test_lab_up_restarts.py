"""``helilab lab up``: a part of the lab that is killed comes back by itself, reaped (no zombie), and
the log says so."""

from __future__ import annotations

import os
import signal

from tests.labproc import Output, helilab, reserve_port, reserve_ports, stop, wait_for
from tests.launch.test_supervise import _children, state_of


def test_a_killed_console_of_lab_up_starts_again_and_leaves_no_zombie(tmp_path, bus_tier):
    port = reserve_ports(3)[0]                     # the rig's console, then the replay slots
    proc = helilab("lab", "up", "--rigs", "1", "--data", str(tmp_path), "--listen", f"tcp/127.0.0.1:{reserve_port()}",
                   "--console-port", str(port), "--lobby-port", str(reserve_port()))
    out = Output(proc)
    try:
        out.until(lambda ls: any("the lab is ready" in ln for ln in ls), 120, "the lab is ready")
        consoles = [pid for pid, cmd in _children(proc.pid).items() if _console(cmd, port)]
        assert len(consoles) == 1, _children(proc.pid)
        os.kill(consoles[0], signal.SIGKILL)     # it may not have said where it serves yet
        out.until(lambda ls: any("started again (restart 1" in ln for ln in ls), 60, "the restart")
        restart = next(i for i, ln in enumerate(out.lines) if "started again (restart 1" in ln)
        assert any("a part stopped: console" in ln and f"(exit code {-signal.SIGKILL})" in ln for ln in out.lines), \
            out.text()[-4000:]
        assert state_of(consoles[0]) is None                                   # reaped, not <defunct>
        wait_for(lambda: [p for p, cmd in _children(proc.pid).items() if _console(cmd, port) and p != consoles[0]],
                 30, "the new console process")
        out.until(lambda ls: any("console for rig" in ln for ln in ls[restart:]), 60, "the new console serving")
        assert not [p for p in _children(proc.pid) if state_of(p) == "Z"], _children(proc.pid)
    finally:
        text = stop(proc, timeout=60)
    assert "Traceback" not in out.text() + text, (out.text() + text)[-4000:]

def _console(cmd: str, port: int) -> bool:
    """The command line of the rig's console (``helilab ui``, which becomes ``python -m app.console``)."""
    return (" ui " in cmd or "-m app.console " in cmd) and f"--port {port} " in cmd + " "
