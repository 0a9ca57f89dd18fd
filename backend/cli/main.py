"""The ``helilab`` command's parser and entry point.

Each subcommand imports only what it uses when it runs, so ``helilab record`` or ``helilab ui``
never load SciPy or python-control. Errors a user can fix (a bad file, a rejected design, no
router) carry ``user_facing = True`` and end the command with their message and exit code 2.
"""

from __future__ import annotations

import argparse
import logging

from backend.bus.logs import LEVELS, configure_logging
from backend.cli import access, camera, foxglove, identify, lab, labnet, lobby, net, rec, replays
from backend.cli.common import net_args
from backend.launch.processes import die_with_parent, run_reporting

log = logging.getLogger("backend.cli")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="helilab", description="Remote lab console for the 3-DOF helicopter")
    ap.add_argument("--log-level", choices=LEVELS, default="info", help="what the processes log (default info)")
    sub = ap.add_subparsers(dest="command", required=True)
    lab.add_commands(sub)
    net.add_commands(sub)
    rec.add_commands(sub)
    access.add_commands(sub)
    access.add_service_command(sub, net_args)
    access.add_lab_config_command(sub)
    foxglove.add_commands(sub)
    identify.add_commands(sub)
    camera.add_commands(sub)
    labnet.add_commands(sub)
    lobby.add_commands(sub)
    replays.add_commands(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.command, args.log_level)
    die_with_parent()
    return run_reporting(args.command, lambda: args.func(args))
