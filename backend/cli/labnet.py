"""A lab of rigs from the command line: ``helilab lab check``, ``up``, ``node``, ``router``, ``guard``, ``proxy``,
``index``.

(``backend/cli/lab.py`` is the lab's maths: ``design`` and ``sim``.)
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from backend.cli import labproxy
from backend.cli.labhost import run_host, stop_event

log = logging.getLogger("backend.cli")
HANDSHAKE_MS = 3000
RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


def cmd_check(args: argparse.Namespace) -> int:
    from backend.lab.config import check_lab

    lab, problems = check_lab(args.file)
    for p in problems:
        print(p.text(args.file), file=sys.stderr)
    if lab is None:
        print(f"helilab lab check: {len(problems)} problem{'s' * (len(problems) != 1)} in {args.file}", file=sys.stderr)
        return 2
    print(f"helilab lab check: {args.file}: lab {lab.name!r}, {len(lab.rigs)} rigs on {len(lab.hosts)} hosts, "
          f"{len(lab.routers)} routers, {len(lab.links)} links, lab router on {lab.lobby!r}"
          + (f", one address {lab.public_url} (Caddy on port {lab.proxy_port})" if lab.proxy_port else "")
          + (f", {lab.replays} replay slot{'s' * (lab.replays != 1)} (the replay service on {lab.lobby!r}, "
             f"ports {lab.replay_port}..{lab.replay_port + lab.replays - 1})" if lab.replays else ", no replays"))
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """The router of one host of the lab, linked to the routers the lab file says, with the lab's ACL."""
    from backend.access.acl import LabAccess, link_settings
    from backend.bus.session import open_session
    from backend.lab.config import load_lab

    lab = load_lab(args.lab)
    if args.host not in lab.routers:
        from backend.access.fields import FieldError

        raise FieldError("host", f"no router on host {args.host!r} in {args.lab}")
    access = LabAccess.load(lab.access)
    ups = lab.uplinks(args.host)
    settings = link_settings(access, args.host, [u.target for u in ups])
    lease_ms = int(lab.link_lease_s * 1000)
    # a handshake this router opened on a link gone silent is given up after 3 s (Zenoh's default, 10 s, would
    # hold the redial back that long once the link speaks again)
    settings.update({"transport/link/tx/lease": lease_ms, "transport/link/tx/keep_alive": 4,
                     "transport/unicast/open_timeout": HANDSHAKE_MS,
                     "connect/retry": RETRY, "scouting/gossip/enabled": False})   # only the file's links
    listen = list(lab.routers[args.host].listen)
    stop = stop_event()
    with open_session("router", listen, [u.endpoint for u in ups], settings=settings):
        log.info("router of %s on %s%s, with the lab's sign-in and access control", args.host, ", ".join(listen),
                 "".join(f"; linked to {u.target} at {u.endpoint}" for u in ups))
        while not stop.wait(0.5):
            pass
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from backend.lab.config import load_lab
    from backend.lab.plan import demo_lab_file

    if args.lab:
        given = _demo_settings(args)
        if given:
            from backend.access.fields import FieldError

            raise FieldError("--lab", f"{', '.join('--' + f for f, _, _ in given)} set a demo lab's settings (lab "
                             f"up --rigs N); a lab file sets its own in its [lab] table "
                             f"({', '.join(e for _, e, _ in given)})")
        lab = load_lab(args.lab)
        if len(lab.hosts) > 1:
            log.warning("%s has %d hosts: lab up runs only the lab router's host %r; run helilab lab node "
                        "--lab %s --host NAME on the others", args.lab, len(lab.hosts), lab.lobby, args.lab)
    else:
        from backend.access.db import default_data_dir

        data = Path(args.data) if args.data else default_data_dir() / "demo-lab"
        settings = {entry: value for _, entry, value in _demo_settings(args)}
        lab = load_lab(demo_lab_file(args.rigs, data.resolve(), args.listen, args.lobby_port, args.console_port,
                                     settings))
    return run_host(lab, lab.lobby, args.host, args.log_level)


def cmd_node(args: argparse.Namespace) -> int:
    from backend.lab.config import load_lab

    lab = load_lab(args.lab)
    if args.host not in lab.hosts:
        from backend.access.fields import FieldError

        raise FieldError("host", f"no host {args.host!r} in {args.lab}; its hosts are {', '.join(lab.hosts)}")
    return run_host(lab, args.host, args.console_host, args.log_level)


def cmd_index(args: argparse.Namespace) -> int:
    """The index of every session: follows each rig's recorder on the bus and writes the lab database."""
    from backend.access.acl import LabAccess
    from backend.access.db import LabDB
    from backend.access.index import SessionIndex
    from backend.bus.session import open_session
    from backend.lab.config import load_lab
    from backend.lab.files import local_file_facts

    lab = load_lab(args.lab)
    db = LabDB(lab.data / "lab.db")
    stop = stop_event()
    with open_session("client", connect=[lab.endpoint_of(lab.lobby)],
                      auth=LabAccess.load(lab.access).credentials("observer")) as session:
        index = SessionIndex(session, db, [r.name for r in lab.rigs],
                             facts=local_file_facts(lab.data / "recordings"))
        log.info("indexing the sessions of %s", ", ".join(r.name for r in lab.rigs))
        try:
            while not stop.wait(0.5):
                index.tick()
        finally:
            index.close()
            db.close()
    return 0


def cmd_guard(args: argparse.Namespace) -> int:
    """The link guard of one host's rigs: lands a leased rig whose lease authority has gone silent."""
    from backend.access.acl import LabAccess
    from backend.bus.session import open_session
    from backend.lab.config import load_lab
    from backend.lab.guard import LinkGuard

    lab = load_lab(args.lab)
    rigs = [r.name for r in lab.rigs_on(args.host)]
    access = LabAccess.load(lab.access)
    ep = [lab.endpoint_of(args.host)]
    stop = stop_event()
    with open_session("client", connect=ep, auth=access.credentials("observer")) as listen, \
            open_session("client", connect=ep, auth=access.credentials("access")) as act:
        guard = LinkGuard(listen, act, rigs, lab.link_grace_s, lease_secret=access.lease_secret)
        log.info("link guard for %s: a leased rig lands %g s after the lease authority's last word",
                 ", ".join(rigs), lab.link_grace_s)
        try:
            while not stop.wait(0.25):
                guard.tick()
        finally:
            guard.close()
    return 0


# lab up's flags for a demo lab's [lab] entries
DEMO_SETTINGS = (("slot", "slot_min"), ("idle", "idle_s"), ("grace", "grace_s"), ("claim", "claim_s"),
                 ("proxy-port", "proxy_port"), ("proxy-tls", "proxy_tls"))


def _demo_settings(args: argparse.Namespace) -> list[tuple[str, str, object]]:
    """(flag, [lab] entry, value) of each demo lab setting given on lab up's command line."""
    out = [(flag, entry, getattr(args, flag.replace("-", "_"))) for flag, entry in DEMO_SETTINGS]
    return [row for row in out if row[2] is not None]


def _default(entry: str):
    from backend.lab.schema import TABLES

    return next(e.default for e in TABLES["lab"][1] if e.name == entry)


def _rig_count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 64:
        raise argparse.ArgumentTypeError(f"a number of rigs 1..64, got {text[:20]!r}")
    return n


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lab", help="a lab of rigs: check its file, run it on one machine or one host of many")
    lsub = p.add_subparsers(dest="lab_command", required=True)
    a = lsub.add_parser("check", help="check a lab file: one message per problem, exit 2 on any")
    a.add_argument("file")
    a.set_defaults(func=cmd_check)
    a = lsub.add_parser("up", help="a whole lab on this machine: N simulated rigs, or a lab file's lab router host")
    g = a.add_mutually_exclusive_group()
    g.add_argument("--rigs", type=_rig_count, default=4, help="simulated rigs of a demo lab (default 4)")
    g.add_argument("--lab", default=None, metavar="FILE", help="the lab file")
    a.add_argument("--data", default=None, help="the demo lab's data folder (default: demo-lab in the data folder)")
    a.add_argument("--listen", default="tcp/127.0.0.1:7447", help="the demo lab router's endpoint")
    a.add_argument("--lobby-port", type=int, default=8080)
    a.add_argument("--console-port", type=int, default=8081, help="the first rig's console port (one a rig)")
    a.add_argument("--host", default="127.0.0.1", help="address the consoles bind to")
    for flag, entry in DEMO_SETTINGS[:4]:
        a.add_argument(f"--{flag}", type=float, default=None, metavar="MIN" if entry.endswith("_min") else "S",
                       help=f"the demo lab's {entry} (default {_default(entry):g}; a lab file sets its own)")
    a.add_argument("--proxy-port", type=int, default=None, metavar="P", dest="proxy_port",
                   help="one address for the demo lab: Caddy on P serves the lobby and every console (default: none)")
    a.add_argument("--proxy-tls", action="store_const", const=True, default=None, dest="proxy_tls",
                   help="with --proxy-port: https, Caddy's own CA")
    a.set_defaults(func=cmd_up)
    a = lsub.add_parser("node", help="what the lab file puts on one host (a rig PC, or the lab router's host)")
    a.add_argument("--lab", required=True, metavar="FILE")
    a.add_argument("--host", required=True, help="this machine's name in the lab file")
    a.add_argument("--console-host", default="127.0.0.1", help="address the consoles bind to")
    a.set_defaults(func=cmd_node)
    a = lsub.add_parser("router", help="one host's router of the lab network, linked and access-controlled")
    a.add_argument("--lab", required=True, metavar="FILE")
    a.add_argument("--host", required=True)
    a.set_defaults(func=cmd_router)
    a = lsub.add_parser("guard", help="land a host's leased rigs when their lease authority falls silent")
    a.add_argument("--lab", required=True, metavar="FILE")
    a.add_argument("--host", required=True)
    a.set_defaults(func=cmd_guard)
    labproxy.add_command(lsub)
    a = lsub.add_parser("index", help="index every rig's recorded sessions in the lab database")
    a.add_argument("--lab", required=True, metavar="FILE")
    a.set_defaults(func=cmd_index)
