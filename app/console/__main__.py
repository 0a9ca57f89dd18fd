"""``python -m app.console`` (what ``helilab ui`` runs): the web console for one rig."""

from __future__ import annotations

import argparse
import sys

from backend.bus.logs import LEVELS, configure_logging
from backend.launch.processes import die_with_parent, run_reporting
from backend.launch.options import add_watcher_args


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="helilab ui", description="the web console for one rig")
    ap.add_argument("--rig", default="default", help="rig name (bundled) or rig TOML file")
    ap.add_argument("--name", default=None, help="rig name on the bus, e.g. a replay's (default: the rig's)")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--replay", action="store_true", help="the rig is a replay: no motor controls")
    ap.add_argument("--log-level", choices=LEVELS, default="info")
    ap.add_argument("--lab-config", default=None, help="the lab's access file: sign in as the console")
    ap.add_argument("--public-origin", action="append", default=[], metavar="URL",
                    help="the address students open when a reverse proxy serves the console, e.g. "
                         "https://heli.example.org (repeatable); pages of other origins are refused")
    ap.add_argument("--sign-in", action="store_true",
                    help="browsers sign in through the lease authority (helilab access); controls follow roles")
    add_watcher_args(ap)                               # --sign-in-at (implies --sign-in), --viewer, --idle-exit
    args = ap.parse_args(argv)
    if args.viewer and not (args.sign_in or args.sign_in_at):
        ap.error("--viewer needs --sign-in or --sign-in-at")
    configure_logging("ui", args.log_level)
    die_with_parent()

    def serve() -> int:
        from app.console.main import run_ui

        auth = None
        if args.lab_config:
            from backend.access.acl import LabAccess

            auth = LabAccess.load(args.lab_config).credentials("console")
        return run_ui(args.rig, args.name, args.connect, args.listen, args.host, args.port, auth=auth,
                      public_origins=tuple(args.public_origin), replay=args.replay,
                      sign_in=args.sign_in, sign_in_at=args.sign_in_at, viewer=args.viewer,
                      idle_exit_s=args.idle_exit)

    return run_reporting("ui", serve)


if __name__ == "__main__":
    sys.exit(main())
