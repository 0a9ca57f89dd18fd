"""``helilab replays --lab FILE``: the lab's replay service, on the lab router's host beside the lobby.

The lab file says the slots (``replays`` of them from ``replay_port``, their addresses from
:func:`backend.lab.plan.replay_urls`), the idle limit, the lab router and the access file; the
service signs in as the bus's ``replays`` identity and answers the lobby
(:mod:`backend.replays.service`), each replay its child, every one stopped when it stops.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("backend.cli")


def cmd_replays(args: argparse.Namespace) -> int:
    from backend.access.acl import LabAccess
    from backend.access.fields import FieldError
    from backend.bus.session import open_session
    from backend.lab.config import load_lab
    from backend.lab.plan import replay_dir, replay_slots
    from backend.launch.processes import stop_event
    from backend.replays.pool import ReplaySettings, ReplaySlots
    from backend.replays.service import ReplayService

    lab = load_lab(args.lab)
    if not lab.replays or not lab.rigs:
        raise FieldError("lab.replays", f"{args.lab} has no replay slots (replays = 0) or no rigs: nothing to serve")
    connect = (lab.endpoint_of(lab.lobby),)
    origins = ((lab.public_url,) if lab.proxy_port else ()) + tuple(args.public_origin)
    settings = ReplaySettings(connect, str(lab.access), args.host, lab.replay_idle_s, args.log_level, origins)
    pool = ReplaySlots(replay_slots(lab, args.host), Path(args.replay_dir) if args.replay_dir else replay_dir(lab),
                       settings)
    stop = stop_event()
    with open_session("client", [], connect, LabAccess.load(lab.access).credentials("replays")) as session:
        svc = ReplayService(session, pool, [r.name for r in lab.rigs])
        log.info("replay service of lab %r: %d slots at %s", lab.name, len(pool.slots),
                 ", ".join(s.url for s in pool.slots))
        try:
            while not stop.wait(1.0):
                pool.reap()
        finally:
            svc.close()
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replays", help="the lab's replay service: the lobby's Replay, each in a console of its own")
    p.add_argument("--lab", required=True, metavar="FILE", help="the lab file")
    p.add_argument("--host", default="127.0.0.1", help="address the replays' consoles bind to")
    p.add_argument("--public-origin", action="append", default=[], metavar="URL",
                   help="an address a reverse proxy serves the replays' consoles under (repeatable)")
    p.add_argument("--replay-dir", default=None, metavar="DIR",
                   help="where the service keeps the recordings it replays (default: replays in the lab's data folder)")
    p.set_defaults(func=cmd_replays)
