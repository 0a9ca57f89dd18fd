"""Command-line options both the ``helilab`` command and the app's processes take: the replay
console's (who signs its browsers in, who may watch, when it stops), each checked as the lab checks
its names."""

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
