"""``helilab lab proxy --lab FILE``: the lab's one address, Caddy in front of the lobby and every console.

The lab router's host runs it as a part of the lab (``helilab lab up``, ``lab node``) when the lab
file sets ``proxy_port``; the Caddyfile is built from the lab file (:mod:`backend.lab.proxy`).
"""

from __future__ import annotations

import argparse
import logging
import subprocess

from backend.launch.processes import dies_with_this_process, stop_child, stop_event

log = logging.getLogger("backend.cli")


def cmd_proxy(args: argparse.Namespace) -> int:
    """The lab's one address: the Caddyfile from the lab file, in the data folder, and Caddy running it
    (a child of this process, stopped with it; Caddy keeps its files in the data folder too)."""
    import os

    from backend.access.fields import FieldError
    from backend.lab.config import load_lab
    from backend.lab.proxy import find_caddy, write_caddyfile

    lab = load_lab(args.lab)
    if not lab.proxy_port or not lab.rigs:
        raise FieldError("--lab", f"{args.lab} sets no proxy_port (or no rigs): the lab has no proxy")
    caddy = find_caddy()
    path = write_caddyfile(lab, args.console_host)
    home = str(lab.data / "caddy")
    env = {**os.environ, "XDG_CONFIG_HOME": home, "XDG_DATA_HOME": home}
    stop = stop_event()
    # Caddy dies with this process, even a killed one: it would keep the lab's port otherwise
    proc = subprocess.Popen([caddy, "run", "--config", str(path), "--adapter", "caddyfile"], env=env,
                            preexec_fn=dies_with_this_process)
    log.info("the lab's one address %s: the lobby at /, the consoles at /rig/<rig>/ (Caddy, %s)",
             lab.public_url, path)
    try:
        while not stop.wait(0.3):
            if proc.poll() is not None:
                log.error("caddy stopped (exit code %s): see its lines above", proc.returncode)
                return 1
    finally:
        stop_child(proc)
    return 0


def add_command(lsub: argparse._SubParsersAction) -> None:
    a = lsub.add_parser("proxy", help="the lab's one address: Caddy in front of the lobby and every console")
    a.add_argument("--lab", required=True, metavar="FILE")
    a.add_argument("--console-host", default="127.0.0.1", help="address the consoles and the lobby bind to")
    a.set_defaults(func=cmd_proxy)
