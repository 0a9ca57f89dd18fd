"""Recording commands: ``helilab record``, ``replay``, ``export``, ``recording repair``."""

from __future__ import annotations

import argparse
import logging
import subprocess
import threading
import time
from pathlib import Path

from backend.bus.keys import REPLAY_PREFIX
from backend.bus.session import open_session
from backend.cli.common import credentials, lease_secret, net_args, rig_key_of
from backend.launch.processes import child_argv, child_env, options, serving, stop_child, stop_event
from backend.launch.options import OPEN_CONSOLE, add_watcher_args, replay_console_host

DEFAULT_DIR = Path("recordings")
log = logging.getLogger("backend.cli")


class ReplayArgError(ValueError):
    user_facing = True


def cmd_record(args: argparse.Namespace) -> int:
    from backend.cli.foxglove import recorder_channels
    from backend.recording.service import RecorderService

    stop = stop_event()
    with open_session("client", args.listen, args.connect, credentials(args, "recorder")) as session:
        svc = RecorderService(session, rig_key_of(args.rig), Path(args.out), derive=recorder_channels(args.rig),
                              leases=args.leases, lease_secret=lease_secret(args) if args.leases else None)
        if not args.service:
            log.info("writing %s", svc.start())
        else:
            log.info("recorder for rig %r waiting for start/stop, files in %s", svc.rig, args.out)
        try:
            while not stop.wait(0.2):
                pass
        finally:
            path = svc.stop()
            svc.close()
            if path is not None:
                log.info("%d messages in %s", svc.last_messages, path)
    return 0


def check_replay_name(name: str | None, lab_config: str | None) -> None:
    """A replay's ``--name`` in a lab with access control must start with ``replay-``: the ACL lets a
    replay use only those names (it may never pose as a live rig), so any other would publish nothing."""
    if name is not None and lab_config and not name.startswith(REPLAY_PREFIX):
        raise ReplayArgError(f"--name {name!r}: in a lab with access control a replay's name starts with "
                             f"{REPLAY_PREFIX!r} (it may not pose as a live rig)")


def check_console_args(args: argparse.Namespace) -> None:
    """``--viewer`` and ``--idle-exit`` are the replay console's: they need one (and ``--viewer`` a sign-in)."""
    if args.no_ui and (args.sign_in_at or args.viewer or args.idle_exit):
        raise ReplayArgError("--sign-in-at, --viewer and --idle-exit are the replay console's: not with --no-ui")
    if args.viewer and not args.sign_in_at:
        raise ReplayArgError("--viewer needs --sign-in-at RIG: the lease authority that signs the viewers in")


def cmd_replay(args: argparse.Namespace) -> int:
    from backend.recording.reader import check_recording
    from backend.recording.replay import Replayer

    check_recording(args.file)          # a wrong file is an error before anything connects
    check_replay_name(args.name, args.lab_config)
    check_console_args(args)
    stop = stop_event()
    with open_session("client", args.listen, args.connect, credentials(args, "replay")) as session:
        rep = Replayer(session, args.file, args.name, args.speed, paused=not args.play)
        where = "".join(f" --connect {ep}" for ep in args.connect)
        log.info("%s as rig %r, %.1f s at %gx, %s", args.file, rep.rig, rep.duration, rep.speed,
                 "playing" if args.play else "paused at 0 until a viewer presses Play")
        ui = None
        if args.no_ui:
            log.info("open a console with: helilab ui --name %s%s", rep.rig, where)
        else:
            args.host = console_host(args)
            ui = _start_console(rep.rig, args, stop)
        try:
            rep.run(stop)
        finally:
            if ui is not None:
                stop_child(ui)
    return 0


def console_host(args: argparse.Namespace) -> str:
    """Where the replay console binds (:func:`replay_console_host`): ``--host`` with ``--sign-in-at``,
    loopback without, which the log says (and that ``--host`` was set aside, if it was)."""
    host = replay_console_host(args.host, bool(args.sign_in_at))
    if not args.sign_in_at:
        open_to_all = OPEN_CONSOLE.format(host=host)
        if host != args.host:
            log.warning("--host %s set aside: %s", args.host, open_to_all)
        else:
            log.info("%s", open_to_all)
    return host


def console_argv(rig: str, args: argparse.Namespace) -> list[str]:
    """The replay console's command line (``python -m app --replay``): its address, the router, and
    who signs its browsers in (``--sign-in-at``), who may watch (``--viewer``), when it stops."""
    lab_config, idle = getattr(args, "lab_config", None), getattr(args, "idle_exit", None)
    return child_argv("console", "--replay", "--name", rig, "--port", str(args.port), "--host", args.host,
                      "--log-level", args.log_level,
                      *options(connect=args.connect,
                               lab_config=str(lab_config) if lab_config else None,   # signs in as the console
                               sign_in_at=getattr(args, "sign_in_at", None), viewer=getattr(args, "viewer", None),
                               idle_exit=f"{idle:g}" if idle else None,
                               # the address a reverse proxy serves it under
                               public_origin=tuple(getattr(args, "public_origin", None) or ())))


def _start_console(rig: str, args: argparse.Namespace, stop: threading.Event) -> subprocess.Popen:
    """The replay's own console; its URL is logged once it answers, and the replay ends (``stop``)
    when the console does (``--idle-exit``: nobody watched it for that long)."""
    proc = subprocess.Popen(console_argv(rig, args), env=child_env())   # it dies with the replay, even killed
    url = f"http://{args.host}:{args.port}"

    def announce() -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            if serving(url):
                log.info("replay console at %s", url)
                break
            time.sleep(0.2)
        else:
            log.error("the replay console did not start at %s", url)
        code = proc.wait()
        if not stop.is_set():
            log.info("the replay console stopped (exit code %s): the replay ends", code)
            stop.set()

    threading.Thread(target=announce, daemon=True).start()
    return proc


def cmd_export(args: argparse.Namespace) -> int:
    from backend.recording.export import export

    out, report = export(args.file, args.format, args.out, args.t_from, args.t_to)
    print(f"helilab export: {report.messages} messages -> {out}")
    if report.problems():
        print(f"helilab export: {report.problems()}")
    return 0


def cmd_repair(args: argparse.Namespace) -> int:
    from backend.recording.reader import repair

    out, report = repair(args.file, args.out)
    print(f"helilab recording repair: {report.messages} messages kept -> {out}")
    if report.problems():
        print(f"helilab recording repair: {report.problems()}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record a rig's bus to MCAP")
    net_args(p)
    p.add_argument("--out", default=str(DEFAULT_DIR), help="folder for the recordings")
    p.add_argument("--service", action="store_true", help="wait for start/stop from the console")
    p.add_argument("--leases", action="store_true",
                   help="obey the lease authority: start/stop must carry the current lease's epoch")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="republish a recording on the bus as a rig named after the file")
    p.add_argument("file", type=Path)
    net_args(p, rig=False)
    p.add_argument("--speed", type=float, default=1.0, help="0.1 to 10")
    p.add_argument("--name", default=None, help="rig name on the bus (default: from the file name)")
    p.add_argument("--port", type=int, default=8081, help="the replay console's web port")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the replay console binds to (with --sign-in-at; without, 127.0.0.1 only)")
    p.add_argument("--no-ui", action="store_true", help="republish only; start no console")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--play", action="store_true",
                       help="play at once (by default the replay waits at 0 for a viewer's Play)")
    start.add_argument("--paused", dest="play", action="store_false", default=False,
                       help="wait at 0 for a viewer's Play (the default; kept for scripts that say it)")
    add_watcher_args(p)                               # passed on to the replay's console
    p.add_argument("--public-origin", action="append", default=[], metavar="URL",
                   help="an address a reverse proxy serves the console under (repeatable)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("export", help="export a recording to CSV (per channel) or MATLAB .mat")
    p.add_argument("file", type=Path)
    p.add_argument("--format", choices=("csv", "mat"), required=True)
    p.add_argument("--from", dest="t_from", type=float, default=None, help="seconds from the start")
    p.add_argument("--to", dest="t_to", type=float, default=None, help="seconds from the start")
    p.add_argument("--out", default=None, help="output folder (csv) or file (mat)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("recording", help="recording maintenance")
    rsub = p.add_subparsers(dest="action", required=True)
    r = rsub.add_parser("repair", help="rewrite what survives of a damaged or unfinalised file")
    r.add_argument("file", type=Path)
    r.add_argument("--out", default=None)
    r.set_defaults(func=cmd_repair)
