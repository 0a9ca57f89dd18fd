"""Accounts and the lab's records from the command line: ``helilab users``, ``invite``, ``book``, ``audit``."""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import getpass
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from backend.access.leases import LeasePolicy

MAX_CSV_BYTES = 5 * 1024 * 1024


def _db(args: argparse.Namespace):
    from backend.access.db import LabDB, default_data_dir

    return LabDB(args.lab_db or default_data_dir() / "lab.db")


def _when(text: str, field: str) -> float:
    """An ISO date-time (``2026-12-14T10:00``, local time unless it names its zone) -> epoch s."""
    from backend.access.fields import FieldError

    try:
        t = _dt.datetime.fromisoformat(text)
    except ValueError:
        raise FieldError(field, f"expected a date and time like 2026-12-14T10:00, got {text[:40]!r}") from None
    if t.tzinfo is None:
        t = t.astimezone()
    return t.timestamp()


def _password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\n")
    first = getpass.getpass("password: ")
    if getpass.getpass("again: ") != first:
        from backend.access.fields import FieldError

        raise FieldError("password", "the two entries differ")
    return first


def cmd_users(args: argparse.Namespace) -> int:
    db = _db(args)
    if args.action == "add":
        pw = _password(args) if (args.password_stdin or sys.stdin.isatty()) else None
        db.add_user(args.name, args.role, args.group, args.email, pw)
        db.audit("cli", "", "user_added", {"name": args.name, "role": args.role, "group": args.group})
        print(f"helilab users: added {args.name} ({args.role}{', group ' + args.group if args.group else ''})"
              + ("" if pw else "; no password yet: set one with helilab users passwd"))
    elif args.action == "import":
        path = Path(args.file)
        if path.stat().st_size > MAX_CSV_BYTES:
            from backend.access.fields import FieldError

            raise FieldError("file", f"{path} is larger than {MAX_CSV_BYTES // 2**20} MiB")
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        n = db.import_users(rows, args.role)
        db.audit("cli", "", "users_imported", {"file": path.name, "count": n})
        print(f"helilab users: imported {n} users from {path}")
    elif args.action == "passwd":
        db.set_password(args.name, _password(args))
        db.audit("cli", "", "password_set", {"name": args.name})
        print(f"helilab users: password of {args.name} set")
    elif args.action == "list":
        rows = db.users()
        if args.json:
            print(json.dumps(rows, indent=2))
        else:
            for r in rows:
                print(f"{r['name']:<24} {r['role']:<8} {r['grp']:<12} {r['email']:<32} "
                      f"{'password set' if r['has_password'] else 'no password'}")
    return 0


def cmd_invite(args: argparse.Namespace) -> int:
    from backend.access.db import default_data_dir
    from backend.access.tokens import lab_secret, make_invite

    db = _db(args)
    secret = lab_secret(Path(args.lab_db).parent / "secret" if args.lab_db else default_data_dir() / "secret")
    token, claims = make_invite(secret, args.group, args.rig, _when(args.t_from, "from"), _when(args.t_to, "to"))
    db.record_invite(claims["jti"], claims["group"], claims["rig"], claims["from"], claims["to"])
    db.audit("cli", args.rig, "invite_made", {"group": args.group, "from": claims["from"], "to": claims["to"]})
    print(f"{args.url.rstrip('/')}/?invite={token}")
    return 0


def cmd_book(args: argparse.Namespace) -> int:
    db = _db(args)
    bid = db.add_booking(args.group, args.rig, _when(args.t_from, "from"), _when(args.t_to, "to"), "cli")
    db.audit("cli", args.rig, "booked", {"group": args.group, "id": bid})
    print(f"helilab book: rig {args.rig} booked for group {args.group} (booking {bid})")
    return 0


def cmd_audit(args: argparse.Namespace) -> int:
    since = _when(args.since, "since") if args.since else None
    rows = _db(args).audit_entries(args.rig, args.user, since, args.limit)
    for r in rows:
        when = _dt.datetime.fromtimestamp(r["t"]).isoformat(timespec="seconds")
        print(f"{when}  {r['user']:<16} {r['rig'] or '-':<12} {r['action']:<16} {json.dumps(r['detail'])}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    def db_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--lab-db", default=None, help="the lab database (default: lab.db in the data folder)")

    p = sub.add_parser("users", help="accounts: add, import, passwd, list")
    usub = p.add_subparsers(dest="action", required=True)
    a = usub.add_parser("add", help="add a user (asks for a password on a terminal)")
    a.add_argument("name")
    a.add_argument("--role", choices=("student", "ta", "admin"), default="student")
    a.add_argument("--group", default="")
    a.add_argument("--email", default="")
    a.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    a = usub.add_parser("import", help="add students from a CSV file with columns name, email, group")
    a.add_argument("file")
    a.add_argument("--role", choices=("student", "ta", "admin"), default="student")
    a = usub.add_parser("passwd", help="set a user's password")
    a.add_argument("name")
    a.add_argument("--password-stdin", action="store_true")
    a = usub.add_parser("list", help="list the users")
    a.add_argument("--json", action="store_true")
    for a in usub.choices.values():
        db_arg(a)
    p.set_defaults(func=cmd_users)

    p = sub.add_parser("invite", help="print a one-time sign-in link for a group on a rig within a time window")
    p.add_argument("--group", required=True)
    p.add_argument("--rig", required=True)
    p.add_argument("--from", dest="t_from", required=True, help="e.g. 2026-12-14T10:00")
    p.add_argument("--to", dest="t_to", required=True)
    p.add_argument("--url", default="http://127.0.0.1:8080", help="the console's public address")
    db_arg(p)
    p.set_defaults(func=cmd_invite)

    p = sub.add_parser("book", help="reserve a rig for a group")
    p.add_argument("--group", required=True)
    p.add_argument("--rig", required=True)
    p.add_argument("--from", dest="t_from", required=True)
    p.add_argument("--to", dest="t_to", required=True)
    db_arg(p)
    p.set_defaults(func=cmd_book)

    p = sub.add_parser("audit", help="what was done, by whom, on which rig")
    p.add_argument("--rig", default=None)
    p.add_argument("--user", default=None)
    p.add_argument("--since", default=None, help="e.g. 2026-12-14T08:00")
    p.add_argument("--limit", type=int, default=200)
    db_arg(p)
    p.set_defaults(func=cmd_audit)




def cmd_access(args: argparse.Namespace) -> int:
    """``helilab access``: the lease authority for the rigs named, until SIGINT/SIGTERM."""
    import logging

    from backend.access.db import default_data_dir
    from backend.access.service import AccessService
    from backend.access.tokens import lab_secret
    from backend.bus.session import open_session
    from backend.cli.common import credentials, lease_secret, rig_key_of
    from backend.launch.processes import stop_event

    policy = lease_policy(args)          # checked before the database is opened
    db = _db(args)
    secret = lab_secret(Path(args.lab_db).parent / "secret" if args.lab_db else default_data_dir() / "secret")
    rigs = [rig_key_of(r) for r in args.rig]
    stop = stop_event()
    with open_session("client", args.listen, args.connect, credentials(args, "access")) as session:
        svc = AccessService(session, db, rigs, secret, policy, lease_secret=lease_secret(args),
                            cameras=[rig_key_of(r) for r in args.camera])
        logging.getLogger("backend.cli").info("lease authority for %s: %g min slots, idle %g s, grace %g s, "
                                              "claim %g s", ", ".join(rigs), args.slot, args.idle, args.grace,
                                              policy.claim_after_s)
        try:
            while not stop.wait(0.5):
                pass
        finally:
            svc.close()
    return 0


def lease_policy(args: argparse.Namespace) -> LeasePolicy:
    """The lease settings of a command line (``--slot`` in minutes, the others in seconds), checked."""
    from backend.access.leases import LeasePolicy

    return LeasePolicy(slot_s=args.slot * 60.0, idle_s=args.idle, grace_s=args.grace, claim_s=args.claim)


def add_service_command(sub: argparse._SubParsersAction, net_args) -> None:
    p = sub.add_parser("access", help="the lease authority: sign-in, queue and leases of rigs")
    net_args(p, rig=False)
    p.add_argument("--rig", action="append", default=[], required=True, help="rig served (repeatable)")
    p.add_argument("--lab-db", default=None)
    p.add_argument("--slot", type=float, default=20.0, help="minutes a lease lasts (default 20)")
    p.add_argument("--idle", type=float, default=180.0, help="seconds without input that end a lease")
    p.add_argument("--grace", type=float, default=10.0, help="seconds after the operator's last browser leaves")
    p.add_argument("--claim", type=float, default=60.0,
                   help="seconds a user granted the rig with no console open has to open one (at least --grace)")
    p.add_argument("--camera", action="append", default=[], metavar="RIG",
                   help="a rig with a camera (repeatable): no hand-over while its camera is not running")
    p.set_defaults(func=cmd_access)


def cmd_lab_config(args: argparse.Namespace) -> int:
    """``helilab lab-config FILE --rig R``: fresh credentials for every identity of the lab."""
    from backend.access.acl import LabAccess
    from backend.access.fields import FieldError

    path = Path(args.file)
    if path.exists() and not args.force:
        raise FieldError("file", f"{path} exists: its passwords are in use (--force makes new ones)")
    try:
        lab = LabAccess.create(path, args.rig)
    except ValueError as exc:          # a rig name that cannot be a key chunk
        raise FieldError("rig", str(exc)) from None
    print(f"helilab lab-config: credentials for {', '.join(sorted(lab.passwords))} on rigs "
          f"{', '.join(lab.rigs)} in {path} (and the router's {lab.dictionary_path.name}); "
          "start the router with helilab router --lab-config " + str(path))
    return 0


def add_lab_config_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lab-config", help="make the lab's access file: fresh credentials for each identity")
    p.add_argument("file")
    p.add_argument("--rig", action="append", required=True, help="a rig of the lab (repeatable)")
    p.add_argument("--force", action="store_true", help="replace an existing file's credentials")
    p.set_defaults(func=cmd_lab_config)
