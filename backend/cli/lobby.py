"""``helilab lobby --lab FILE``: the lab's one page (the app's own process, ``python -m app.lobby``).

The lab file says which rigs the lobby shows, where each rig's console is, the lab router it
connects to, the access file it signs in with and its port; this command turns that into the
lobby's arguments and runs it in this process (no import of the app). Its Replay asks the lab's
replay service (``helilab replays --lab``, :mod:`backend.cli.replays`).
"""

from __future__ import annotations

import argparse
import os
import sys

from backend.lab.plan import console_urls, lobby_argv
from backend.launch.processes import child_argv


def cmd_lobby(args: argparse.Namespace) -> int:
    from backend.lab.config import load_lab

    lab = load_lab(args.lab)
    argv = child_argv("lobby", *lobby_argv(lab, console_urls(lab, args.host), args.host, args.port),
                      log_level=args.log_level)
    for url in args.public_origin:
        argv += ["--public-origin", url]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, argv)
    return 0    # pragma: no cover (execv does not return)


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lobby", help="the lab's one page: every rig's card, the TA overview, the recordings")
    p.add_argument("--lab", required=True, metavar="FILE", help="the lab file")
    p.add_argument("--host", default="127.0.0.1", help="address the lobby (and the consoles it links to) bind to")
    p.add_argument("--port", type=int, default=None, help="the lobby's port (default: the lab file's lobby_port)")
    p.add_argument("--public-origin", action="append", default=[], metavar="URL",
                   help="the address a reverse proxy serves the lobby under (repeatable)")
    p.set_defaults(func=cmd_lobby)
