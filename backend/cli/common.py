"""What every subcommand shares: the stop event, the rig and network arguments."""

from __future__ import annotations

import argparse
import signal
import subprocess
import threading
import urllib.request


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


def design_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="default", help="bundled rig name or rig TOML file")
    p.add_argument("--config", default=None, help="lab configuration TOML (default: the report's values)")


def net_args(p: argparse.ArgumentParser, rig: bool = True) -> None:
    if rig:
        p.add_argument("--rig", default="default", help="rig name (bundled) or rig TOML file")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; routers and peers)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--lab-config", default=None, metavar="FILE",
                   help="the lab's access file: sign in to its router as this command's identity")


def credentials(args: argparse.Namespace, identity: str) -> tuple[str, str] | None:
    """(user, password) of ``identity`` from ``--lab-config``, or None on an open bus."""
    if not getattr(args, "lab_config", None):
        return None
    from backend.access.acl import LabAccess

    return LabAccess.load(args.lab_config).credentials(identity)


def rig_key_of(rig: str) -> str:
    """The bus name of a rig given by bundled name or file."""
    from backend.bus.keys import rig_key
    from plant.params import load_rig

    return rig_key(load_rig(rig).name)


def serving(url: str, timeout: float = 0.3) -> bool:
    """True once the web server at ``url`` answers its page."""
    try:
        with urllib.request.urlopen(url.rstrip("/") + "/", timeout=timeout) as r:
            return r.status == 200
    except OSError:
        return False


def rig_arg(text: str) -> str:
    """A rig's name on the bus (argparse type), e.g. the lab rig a replay's console signs in at."""
    from backend.bus.keys import check_rig

    try:
        return check_rig(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def user_arg(text: str) -> str:
    """An account's name (argparse type), checked as the lab's names are (``--viewer``)."""
    from backend.access.fields import FieldError, check_name

    try:
        return check_name(text, "viewer")
    except FieldError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def idle_seconds(text: str) -> float:
    """``--idle-exit`` (argparse type): 5 s to a day."""
    try:
        s = float(text)
    except ValueError:
        s = -1.0
    if not 5.0 <= s <= 86400.0:
        raise argparse.ArgumentTypeError(f"seconds 5..86400, got {text[:20]!r}")
    return s


def add_watcher_args(p: argparse.ArgumentParser) -> None:
    """A replay console's options, one definition for ``helilab ui`` and ``helilab replay`` (which
    passes them on): who signs its browsers in, who may watch, when it stops."""
    p.add_argument("--sign-in-at", type=rig_arg, default=None, metavar="RIG",
                   help="the lab rig whose lease authority signs the console's browsers in (a replay's)")
    p.add_argument("--viewer", type=user_arg, default=None, metavar="NAME",
                   help="only this user, teaching assistants and admins get the console (with sign-in)")
    p.add_argument("--idle-exit", type=idle_seconds, default=None, metavar="S",
                   help="stop (a replay with its console) once no signed-in browser has had the console "
                        "open for S seconds")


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


PARENT_ENV = "HELILAB_PARENT_PID"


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
