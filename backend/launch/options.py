"""Command-line options both the ``helilab`` command and the app's processes take: the replay
console's (who signs its browsers in, who may watch, when it stops, where it binds without sign-in),
each checked as the lab checks its names."""

from __future__ import annotations

import argparse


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


OPEN_CONSOLE = ("the replay console is open to anyone who reaches it: bound to {host} only; "
                "use --sign-in-at to share it")


def replay_console_host(host: str, signed_in: bool) -> str:
    """The address a replay console binds to: ``host`` when its browsers sign in, else loopback.

    Without sign-in every browser gets the replay's every control (Play, Pause, seek), so such a
    console is reachable from this machine only, whatever ``--host`` asked for (a loopback address
    given is kept). The CLI and the console both ask this, so the URL announced is the one bound.
    """
    if signed_in or is_loopback(host):
        return host
    return "127.0.0.1"


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is this machine's loopback only."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
