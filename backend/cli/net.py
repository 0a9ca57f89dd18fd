"""The networked commands: ``helilab up``, ``backend``, ``plant``, ``router``, ``ui``."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from backend.bus.session import DEFAULT_ENDPOINT, open_session
from backend.cli.common import credentials, lease_secret, net_args, rig_key_of
from backend.launch.processes import child_argv, child_env, options, serving, stop_child, stop_event
from backend.launch.supervise import Supervisor

log = logging.getLogger("backend.cli")
ACCESS_FILE = "lab-access.json"


def cmd_router(args: argparse.Namespace) -> int:
    listen = args.listen or [DEFAULT_ENDPOINT]
    settings = None
    if args.lab_config:
        from backend.access.acl import LabAccess

        settings = LabAccess.load(args.lab_config).router_settings()
    stop = stop_event()
    with open_session("router", listen, args.connect, settings=settings):
        log.info("listening on %s%s", ", ".join(listen),
                 " with the lab's sign-in and access control" if settings else " (open: no access control)")
        while not stop.wait(0.5):
            pass
    return 0


def cmd_backend(args: argparse.Namespace) -> int:
    if args.mode == "client" and args.listen:     # before anything slow is imported
        from backend.bus.session import SessionError

        raise SessionError(f"a client cannot listen (--listen {' '.join(args.listen)}): use --mode peer, "
                           "or run 'helilab router --listen ...' and connect the backend to it")
    plant = args.plant
    if args.hil_emulator:
        if plant != "hil":
            log.error("--hil-emulator emulates the HIL board: use it with --plant hil")
            return 2
        plant = "hil-emulator"
    elif plant == "hil" and not _sdk_installed():
        from plant.io.quanser_hil import INSTALL_HINT

        log.error("%s", INSTALL_HINT)
        return 2
    from backend.runtime.service import run_backend
    from backend.runtime.spec import backend_spec
    spec, mvar = backend_spec(args.rig, args.config, plant, args.mode, args.listen, args.connect,
                              args.rate, args.spin, args.seed, args.rt, args.log_level,
                              credentials(args, "backend"), args.leases, args.sim_truth, lease_secret(args))
    if args.cpu is not None:
        spec = replace(spec, cpu=args.cpu)
    return run_backend(spec, mvar)


def _sdk_installed() -> bool:
    """Whether Quanser's SDK for Python (``quanser.hardware``) can be imported, without importing it."""
    import importlib.util

    try:
        return importlib.util.find_spec("quanser.hardware") is not None
    except (ImportError, ValueError):
        return False


def cmd_plant(args: argparse.Namespace) -> int:
    from backend.bus.keys import RigKeys
    from plant.io.zenoh_plant import serve_simulated_rig
    from plant.params import load_rig
    from plant.sim.simulator import SimConfig

    prm = load_rig(args.rig)
    k = RigKeys(rig_key_of(args.rig))
    stop = stop_event()
    with open_session(args.mode, args.listen, args.connect, credentials(args, "plant")) as session:
        log.info("simulated rig %r at %g Hz on the I/O protocol", k.rig, args.rate)
        serve_simulated_rig(prm, session, k.io_encoders, k.io_volts, args.rate, SimConfig(seed=args.seed),
                            stop=stop)
    return 0


def lab_data(data: str | None) -> Path:
    """The lab's data folder: ``--data``, else ``$HELILAB_DATA``, else ``~/.local/share/helilab``."""
    from backend.access.db import default_data_dir

    return Path(data).expanduser() if data else default_data_dir()


def prepare_access(data: Path, rig: str) -> tuple[Path, str | None]:
    """The lab access file in ``data`` (made once with fresh credentials, or again when it lacks
    ``rig``) and, on a first start, a new ``admin`` account: (access file, admin's password or None).
    """
    import secrets

    from backend.access.acl import AccessConfigError, LabAccess, StaleAccessFile
    from backend.access.db import LabDB
    from backend.cli.common import rig_key_of

    data.mkdir(parents=True, exist_ok=True)
    path, key = data / ACCESS_FILE, rig_key_of(rig)
    rigs: tuple[str, ...] = ()
    try:
        lab = LabAccess.load(path) if path.exists() else None
        rigs = lab.rigs if lab else ()
    except StaleAccessFile as exc:          # an older helilab's: this host's parts all read the new one
        log.info("the lab access file lacks identities added since it was made: made anew")
        lab, rigs = None, exc.rigs
    except AccessConfigError as exc:
        raise AccessConfigError(f"{exc}: move it away and helilab up makes a new one") from None
    if lab is None or key not in lab.rigs:
        LabAccess.create(path, tuple(r for r in rigs if r != key) + (key,))
    db = LabDB(data / "lab.db")
    try:
        if any(u["role"] == "admin" for u in db.users()):
            return path, None
        if db.user("admin") is not None:
            raise AccessConfigError(f"{data / 'lab.db'} has no admin, and a user named admin is not one: "
                                    "add one with helilab users add NAME --role admin")
        password = secrets.token_urlsafe(12)
        db.add_user("admin", "admin", password=password)
        db.audit("up", "", "user_added", {"name": "admin", "role": "admin"})
        return path, password
    finally:
        db.close()


def cmd_up(args: argparse.Namespace) -> int:
    """Router, lease authority, backend, recorder service and console, each its own process, with
    the lab's sign-in and access control; a part that stops is started again (:mod:`backend.launch.supervise`);
    Ctrl-C stops all."""
    from backend.cli.access import lease_policy

    lease_policy(args)                   # checked before any part starts
    endpoint = args.listen[0] if args.listen else DEFAULT_ENDPOINT
    data = lab_data(args.data)
    access_file, admin_password = prepare_access(data, args.rig)
    py = child_argv("helilab", log_level=args.log_level)
    env = child_env()          # each part dies with this process, even when it is killed
    env["HELILAB_DATA"] = str(data)    # one data folder for every part (the camera's key, the database)
    lab = ["--lab-config", str(access_file)]
    net = ["--connect", endpoint, *lab]
    log.info("starting the lab on the simulated rig %r: router at %s, lease authority, backend, recorder, "
             "console, Foxglove server at ws://127.0.0.1:%d (read only); data in %s",
             args.rig, endpoint, args.foxglove_port, data)
    if admin_password is not None:       # at once: a lab that then fails to start must not lose it
        _say_admin(admin_password, data)
    sup = Supervisor()
    sup.start("router", [*py, "router", "--listen", endpoint, *lab], env)
    time.sleep(0.5)
    sup.start("lease authority", [*py, "access", "--rig", args.rig, *net, "--lab-db", str(data / "lab.db"),
                                  "--slot", str(args.slot), "--idle", str(args.idle), "--grace", str(args.grace),
                                  "--claim", str(args.claim),
                                  *(["--camera", args.rig] if args.camera != "none" else [])], env)   # hand-over
    # --rt: real-time scheduling for the loop where the OS allows it (it sleeps, so it costs nothing)
    sup.start("backend", [*py, "backend", "--rig", args.rig, *net, "--rt", "--leases"], env)
    sup.start("recorder", [*py, "record", "--service", "--leases", "--rig", args.rig, *net, "--out", args.recordings],
              env)
    sup.start("console", [*py, "ui", "--rig", args.rig, *net, "--sign-in", "--port", str(args.port),
                          "--host", args.host], env)
    # last, so the console starts first; optional: the lab flies without them (the video panel says "no video")
    sup.start("foxglove", [*py, "foxglove", "--rig", args.rig, *net, "--port", str(args.foxglove_port)], env, at=-1)
    if args.camera == "test":
        sup.start("camera", [*py, "camera", "--rig", args.rig, *net, "--source", "test",
                             "--port", str(args.camera_port)], env, at=-1)
    stop = stop_event()
    url, announced, t0 = f"http://{args.host}:{args.port}", False, time.monotonic()
    try:
        while not stop.wait(0.3):
            sup.check()                      # a part that stopped is reaped, said, and started again
            if not announced and serving(url):
                announced = True
                log.info("the lab is ready after %.1f s: open %s, sign in, Join queue, Arm, Take off, then fly "
                         "with the stick (Ctrl-C stops "
                         "everything, motors at 0 V first)", time.monotonic() - t0, url)
                if admin_password is None:
                    _say_admin(None, data)
    finally:
        for _, p in reversed(sup.running()):     # console and backend first, the router last
            stop_child(p)
    return 0


def _say_admin(password: str | None, data: Path) -> None:
    """The admin account, once: its password on the first start, how to reset it later (stdout)."""
    if password is not None:
        print(f"helilab up: first start: sign in as admin with password {password}\n"
              f"helilab up: (shown once; change it with helilab users passwd admin --lab-db {data / 'lab.db'})",
              flush=True)
    else:
        print(f"helilab up: sign in with your account; a forgotten admin password is reset with "
              f"helilab users passwd admin --lab-db {data / 'lab.db'}", flush=True)


def cmd_ui(args: argparse.Namespace) -> int:
    """The console is the app's own process: run ``python -m app`` in this one (no import of the app)."""
    argv = [*child_argv("console"), "--rig", args.rig, "--port", str(args.port), "--host", args.host,
            "--log-level", args.log_level,
            *options(name=args.name, connect=args.connect, listen=args.listen, lab_config=args.lab_config,
                     public_origin=args.public_origin, sign_in=args.sign_in)]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, argv)
    return 0    # pragma: no cover (execv does not return)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """``ui``, ``up``, ``backend``, ``plant`` and ``router``, each with its options."""
    for add in (_add_ui, _add_up, _add_backend, _add_plant, _add_router):
        add(sub)


def _add_ui(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ui", help="the web console for one rig")
    net_args(p)
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--host", default="127.0.0.1", help="bind address (default: this machine only)")
    p.add_argument("--name", default=None, help="rig name on the bus, e.g. a replay's (default: the rig's)")
    p.add_argument("--public-origin", action="append", default=[], metavar="URL",
                   help="the address students open through a reverse proxy (repeatable)")
    p.add_argument("--sign-in", action="store_true",
                   help="browsers sign in through the lease authority (helilab access) and get their role's controls")
    p.set_defaults(func=cmd_ui)


def _add_up(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start the whole lab on the simulated plant")
    p.add_argument("--port", type=int, default=8080, help="web console port")
    p.add_argument("--host", default="127.0.0.1", help="address the console binds to")
    p.add_argument("--rig", default="default")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"router endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--recordings", default="recordings", help="folder for recorded sessions")
    p.add_argument("--foxglove-port", type=int, default=8765, help="Foxglove WebSocket port (read only)")
    p.add_argument("--camera", choices=("none", "test"), default="none",
                   help="test: a camera service drawing the simulated rig (helilab camera --source test)")
    p.add_argument("--camera-port", type=int, default=8090, help="the camera player's port")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the lab's data folder: database, access file (default $HELILAB_DATA, else "
                        "~/.local/share/helilab)")
    p.add_argument("--slot", type=float, default=20.0, help="minutes a lease lasts (default 20)")
    p.add_argument("--idle", type=float, default=180.0, help="seconds without operator input that end a lease")
    p.add_argument("--grace", type=float, default=10.0,
                   help="seconds after the operator's last browser left that end a lease")
    p.add_argument("--claim", type=float, default=60.0,
                   help="seconds a user granted the rig with no console open has to open one (at least --grace)")
    p.set_defaults(func=cmd_up)


def _add_backend(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("backend", help="the real-time loop and its configuration service")
    net_args(p)
    p.add_argument("--config", default=None, help="lab configuration TOML")
    p.add_argument("--plant", choices=("sim", "zenoh", "hil"), default="sim",
                   help="sim: lockstep simulator; zenoh: a rig speaking the I/O protocol; "
                        "hil: a Quanser HIL board (needs Quanser's SDK for Python)")
    p.add_argument("--hil-emulator", action="store_true",
                   help="with --plant hil: fly the HIL adapter on an emulated board (the simulator), no SDK needed")
    p.add_argument("--mode", choices=("client", "peer"), default="client",
                   help="Zenoh session mode (a client connects to a router; only a peer may --listen)")
    p.add_argument("--rate", type=float, default=None, help="loop rate in Hz (default: the config's, 500)")
    p.add_argument("--spin", action="store_true", help="spin-wait before each deadline (real hardware)")
    p.add_argument("--rt", action="store_true", help="ask for real-time scheduling for the loop process")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="pin the loop process to CPU N (the other processes stay off it only if told so)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sim-truth", default=None, metavar="FILE",
                   help="a rig file the simulated plant flies instead of --rig's (a rig whose file is off; "
                        "its [sim] table may set pitch_bias and noise_std)")
    p.add_argument("--leases", action="store_true",
                   help="obey the lease authority (helilab access): commands, arm and configuration "
                        "changes must carry the current lease's epoch; kill is always accepted")
    p.set_defaults(func=cmd_backend)


def _add_plant(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plant", help="a simulated rig speaking the I/O protocol (encoder counts out, volts in)")
    net_args(p)
    p.add_argument("--mode", choices=("client", "peer"), default="client")
    p.add_argument("--rate", type=float, default=500.0)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_plant)


def _add_router(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="a Zenoh router for a lab network")
    net_args(p, rig=False)
    p.set_defaults(func=cmd_router)
