"""``helilab foxglove``: Foxglove's own WebSocket server fed from a rig's bus; the recorder's 3D channels."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable
from typing import Any

from backend.cli.common import net_args, rig_key_of

log = logging.getLogger("backend.cli")


def recorder_channels(rig: str) -> Callable[[], Any]:
    """A factory of the rig's transform and scene channels, one derivation per recorded session.

    ``rig`` is a bundled rig name or a rig file (its lengths size the scene).
    """
    from backend.foxglove.rig import rig_channels
    from plant.params import load_rig

    prm, name = load_rig(rig), rig_key_of(rig)
    return lambda: rig_channels(prm, name)


def cmd_foxglove(args: argparse.Namespace) -> int:
    from backend.bus.session import open_session
    from backend.cli.common import credentials
    from backend.launch.processes import stop_event
    from backend.foxglove.params import check_tuning
    from backend.foxglove.server import RigBridge
    from plant.params import load_rig

    check_tuning(args.allow_tuning, bool(args.lab_config))      # before anything connects
    prm = load_rig(args.rig)
    rig = args.name or rig_key_of(args.rig)
    stop = stop_event()
    with open_session("client", args.listen, args.connect, credentials(args, "observer")) as session:
        bridge = RigBridge(session, rig, prm, args.host, args.port, args.allow_tuning, signed_in=bool(args.lab_config))
        log.info("Foxglove WebSocket server for rig %r at ws://%s:%d (%s%s); in Foxglove: Open connection, "
                 "Foxglove WebSocket", rig, args.host, bridge.port,
                 "parameters settable" if args.allow_tuning else "read only",
                 ", replay playback control" if bridge.replay is not None else "")
        try:
            while not stop.wait(0.5):
                pass
        finally:
            bridge.close()
            log.info("%d messages served, %d dropped", bridge.sent, bridge.dropped)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("foxglove", help="Foxglove's WebSocket server fed from a rig's bus (live data, "
                                        "parameters, replay control)")
    net_args(p)
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default: this machine only)")
    p.add_argument("--name", default=None, help="rig name on the bus, e.g. a replay's (default: the rig's)")
    p.add_argument("--allow-tuning", action="store_true",
                   help="let Foxglove clients set the configuration's parameters (default: read only)")
    p.set_defaults(func=cmd_foxglove)
