"""What every subcommand shares: the rig and network arguments, credentials from the access file.

Process plumbing (stop events, children, reporting a run) lives in :mod:`backend.launch`, which
the app's processes use too."""

from __future__ import annotations

import argparse


def design_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="default", help="bundled rig name or rig TOML file")
    p.add_argument("--config", default=None, help="lab configuration TOML (default: the report's values)")


def net_args(p: argparse.ArgumentParser, rig: bool = True) -> None:
    if rig:
        p.add_argument("--rig", default="default", help="rig name (bundled) or rig TOML file")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; routers and peers)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--lab-config", default=None, metavar="FILE",
                   help="the lab's access file: sign in to its router as this command's identity")


def credentials(args: argparse.Namespace, identity: str) -> tuple[str, str] | None:
    """(user, password) of ``identity`` from ``--lab-config``, or None on an open bus."""
    if not getattr(args, "lab_config", None):
        return None
    from backend.access.acl import LabAccess

    return LabAccess.load(args.lab_config).credentials(identity)


def lease_secret(args: argparse.Namespace) -> str:
    """The lease secret of ``--lab-config`` (it makes each lease's key), or ``""`` on an open bus."""
    if not getattr(args, "lab_config", None):
        return ""
    from backend.access.acl import LabAccess

    return LabAccess.load(args.lab_config).lease_secret


def rig_key_of(rig: str) -> str:
    """The bus name of a rig given by bundled name or file."""
    from backend.bus.keys import rig_key
    from plant.params import load_rig

    return rig_key(load_rig(rig).name)
