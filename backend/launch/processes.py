"""A lab part's life as a process: started as a child that dies with its parent, stopped with
SIGINT (0 V first), its stop event set from a signal, its errors reported as a user reads them.

Both the ``helilab`` command (and the replay service, which starts the replays) and the app's own
processes (console, lobby: dying with their parent, reporting a run) use these; neither reaches
into the other for them.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import urllib.request

PARENT_ENV = "HELILAB_PARENT_PID"

# the programs a lab part runs, by name: one table, read by child_argv
PROGRAMS = {"helilab": "backend.cli", "console": "app.console", "lobby": "app.lobby"}


def child_argv(program: str, *args: str, log_level: str | None = None) -> list[str]:
    """The command line of a lab part started by this process: ``program`` (a name of
    :data:`PROGRAMS`) in this Python, with ``--log-level`` first when given, then ``args``.

    >>> child_argv("helilab", "router", log_level="info")[1:]
    ['-m', 'backend.cli', '--log-level', 'info', 'router']
    """
    if program not in PROGRAMS:
        raise ValueError(f"unknown program {program!r}: one of {', '.join(PROGRAMS)}")
    argv = [sys.executable, "-m", PROGRAMS[program]]
    if log_level is not None:
        argv += ["--log-level", log_level]
    return argv + [str(a) for a in args]


def options(**flags: object) -> list[str]:
    """Command-line options from keyword values, in their order (``lab_config`` is ``--lab-config``):
    a list or tuple repeats the option once a value, ``True`` is a bare option, ``None``, ``False``
    and ``""`` leave it out, anything else is one value.

    >>> options(connect=["a", "b"], lab_config=None, sign_in=True, port=8080)
    ['--connect', 'a', '--connect', 'b', '--sign-in', '--port', '8080']
    """
    out: list[str] = []
    for name, value in flags.items():
        flag = "--" + name.replace("_", "-")
        if value is None or value is False or value == "":
            continue
        if value is True:
            out.append(flag)
        elif isinstance(value, (list, tuple)):
            for v in value:
                out += [flag, str(v)]
        else:
            out += [flag, str(value)]
    return out


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM (installed in the main thread only)."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: set_from_handler(stop))
    return stop


def set_from_handler(event: threading.Event) -> None:
    """Set ``event`` from a signal handler: from another thread, since the handler runs in the main
    thread between two bytecodes, possibly while that thread holds the event's own lock (inside
    ``wait``), where setting it directly would wait on itself forever."""
    threading.Thread(target=event.set, name="helilab-stop", daemon=True).start()


def serving(url: str, timeout: float = 0.3) -> bool:
    """True once the web server at ``url`` answers its page."""
    try:
        with urllib.request.urlopen(url.rstrip("/") + "/", timeout=timeout) as r:
            return r.status == 200
    except OSError:
        return False


def stop_child(proc: subprocess.Popen, timeout: float = 8.0) -> None:
    """SIGINT a child process (it puts 0 V and closes cleanly), and kill it if it has not stopped."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)                   # reaped: gone (its ports free) when this returns


def dies_with_this_process() -> None:
    """``preexec_fn`` for a program that cannot call :func:`die_with_parent` itself (Caddy): in the
    child, before it runs, SIGTERM is asked for when its parent dies, even by SIGKILL (Linux; else nothing)."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)    # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def child_env() -> dict[str, str]:
    """The environment for a part of the lab started by this process: it dies with its parent."""
    import os

    return {**os.environ, PARENT_ENV: str(os.getpid())}


def die_with_parent() -> None:
    """A part started by ``helilab up`` or ``helilab replay`` gets SIGTERM (0 V, clean stop) when
    its parent dies, even by SIGKILL, instead of flying on unsupervised (Linux; elsewhere a no-op)."""
    import ctypes
    import os

    want = os.environ.get(PARENT_ENV)
    if not want:
        return
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)          # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != want:                      # the parent died before prctl took hold
        os.kill(os.getpid(), signal.SIGTERM)


def run_reporting(command: str, fn) -> int:
    """``fn()``'s exit code; an error a user can fix (``user_facing``, or an OSError) is printed as
    ``helilab <command>: ...`` with exit code 2, and a Ctrl-C that came before the command's own
    handlers were in place ends it with 130, both without a traceback. Anything else is a bug: raised."""
    import logging
    import sys

    try:
        return int(fn() or 0)
    except KeyboardInterrupt:
        logging.getLogger("backend.cli").info("interrupted")
        return 130
    except Exception as exc:
        if getattr(exc, "user_facing", False) or isinstance(exc, OSError):
            print(f"helilab {command}: {exc}", file=sys.stderr)
            return 2
        raise
