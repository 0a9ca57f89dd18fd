"""``helilab camera``: the camera service of one rig (a V4L2 device, or the test source)."""

from __future__ import annotations

import argparse
import logging
import re

from backend.cli.common import credentials, net_args, rig_key_of

from backend.launch.processes import stop_event

log = logging.getLogger("backend.cli")
SIZE = re.compile(r"^(\d{2,4})x(\d{2,4})$")


class CameraArgError(ValueError):
    user_facing = True


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480); 16..4096 pixels each way, even (the video encoders need it)."""
    m = SIZE.match(text.strip())
    if not m:
        raise CameraArgError(f"--size must be WIDTHxHEIGHT such as 640x480, got {text!r}")
    w, h = int(m[1]), int(m[2])
    if not (16 <= w <= 4096 and 16 <= h <= 4096) or w % 2 or h % 2:
        raise CameraArgError(f"--size {text}: width and height must be even and within 16..4096")
    return w, h


def cmd_camera(args: argparse.Namespace) -> int:
    from pathlib import Path

    from backend.bus.camera import SECRET_FILE, check_url, load_secret
    from backend.bus.session import open_session
    from backend.camera.service import CameraService
    from plant.params import load_rig

    size = parse_size(args.size)
    if not 1.0 <= args.fps <= 60.0:
        raise CameraArgError(f"--fps must be within 1..60, got {args.fps:g}")
    if not 0.5 <= args.record_fps <= min(args.fps, 30.0):
        raise CameraArgError(f"--record-fps must be within 0.5..min(--fps, 30), got {args.record_fps:g}")
    if args.public_url and not check_url(args.public_url):
        raise CameraArgError(f"--public-url must be a plain http(s) URL without query, got {args.public_url!r}")
    if not 0 <= args.port <= 65535:
        raise CameraArgError(f"--port must be within 0..65535, got {args.port}")
    source = "test" if args.source == "test" else args.device
    prm = load_rig(args.rig)
    secret = load_secret(Path(args.data) / SECRET_FILE if args.data else None)
    stop = stop_event()
    with open_session("client", args.listen, args.connect, credentials(args, "camera")) as session:
        svc = CameraService(session, rig_key_of(args.rig), prm, source, size, args.fps, secret, args.host,
                            args.port, args.public_url, args.record_fps)
        log.info("camera of rig %r from %s at %dx%d, %g fps; player at %s/player (signed links from the "
                 "console only)", svc.keys.rig, source, size[0], size[1], args.fps, svc.url)
        try:
            while not stop.wait(0.2):
                pass
        finally:
            svc.close()
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("camera", help="live video of a rig: a V4L2 camera or the test source")
    net_args(p)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--device", default="/dev/video0", help="V4L2 device (default /dev/video0)")
    src.add_argument("--source", choices=("test",), default=None,
                     help="test: draw the simulated rig from its telemetry, the tick burnt in")
    p.add_argument("--size", default="640x480", help="frame size WIDTHxHEIGHT (default 640x480)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    p.add_argument("--record-fps", type=float, default=10.0, help="frames per second put on the bus for "
                   "recordings and replays (default 10)")
    p.add_argument("--host", default="127.0.0.1", help="address the player binds to (default this machine only)")
    p.add_argument("--port", type=int, default=8090, help="the player's port (default 8090)")
    p.add_argument("--public-url", default="", metavar="URL",
                   help="where browsers reach the player through a reverse proxy, e.g. https://heli.example.org/camera")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the lab's data folder, where the key of the console's signed links is (default "
                        "$HELILAB_DATA, else ~/.local/share/helilab)")
    p.set_defaults(func=cmd_camera)
