"""A bus only the lab can use: the lab's identities, their credentials and the router's access control.

The router is the one place that enforces who may do what (every other process is a Zenoh
client: peers could bypass a router's rules). Each process signs in to the router with its
identity's user and password (``transport/auth/usrpwd``); the router's ``access_control``
then allows, per identity, only what that part of the lab does, on its rigs' keys.

Who may write and who may read each key is one table, :data:`backend.access.rights.RIGHTS`;
:data:`GRANTS` (per identity) is derived from it, and so is this module's docstring's table
below (``python -m backend.access.rights`` prints both as the docs' access control page shows them). The ``replay``
identity acts on replay rigs (``replay-…``) only; those of :data:`~backend.access.rights.ON_REPLAYS`
have their rights on replay rigs too.

The lab's own keys (``helilab/lab/...``, :data:`~backend.bus.keys.LAB_SUFFIXES`) are granted by
``lab_ask`` and ``lab_answer``. Everything else is denied (``default_permission: deny``). The lab file (JSON) holds the
passwords and the lease secret (which makes each lease's key,
:func:`backend.access.rights.lease_key`), and is written readable by its owner only; the
router's user dictionary beside it.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.access.rights import IDENTITIES, ON_REPLAYS, Grants, derive_grants, markdown, watched_tokens
from backend.bus.keys import LAB, REPLAY_PREFIX, ROOT, check_rig

__all__ = ["GRANTS", "IDENTITIES", "WATCHED_TOKENS", "AccessConfigError", "Grants", "LabAccess", "StaleAccessFile",
           "access_control", "link_settings", "router_zid"]


GRANTS: dict[str, Grants] = derive_grants()
# the liveliness tokens a watching identity sees: the rigs' and their cameras'
WATCHED_TOKENS = watched_tokens()
__doc__ = (__doc__ or "") + "\n" + markdown()


@dataclass
class LabAccess:
    """The lab file: the router's own login, each identity's password, the rigs they serve."""

    rigs: tuple[str, ...]
    passwords: dict[str, str] = field(default_factory=dict)
    router_password: str = ""
    path: Path | None = None
    lease_secret: str = field(default="", repr=False)   # makes each lease's key (rights.lease_key)

    @classmethod
    def create(cls, path: str | Path, rigs: list[str] | tuple[str, ...]) -> "LabAccess":
        """Fresh random credentials for every identity, written to ``path`` (mode 0600)."""
        lab = cls(tuple(check_rig(r) for r in rigs), {i: secrets.token_urlsafe(24) for i in IDENTITIES},
                  secrets.token_urlsafe(24), Path(path), secrets.token_urlsafe(32))
        lab.save()
        return lab

    @classmethod
    def load(cls, path: str | Path) -> "LabAccess":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
            lab = cls(tuple(check_rig(r) for r in data["rigs"]), {str(k): str(v) for k, v in data["passwords"].items()},
                      str(data["router_password"]), path, str(data.get("lease_secret", "")))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise AccessConfigError(f"{path}: not a helilab lab access file ({exc})") from None
        missing = [i for i in IDENTITIES if i not in lab.passwords] + ([] if lab.lease_secret else ["the lease secret"])
        if missing:
            raise StaleAccessFile(lab.rigs, f"{path}: no credentials for {missing} (made by an older helilab): make it anew, "
                                    f"helilab lab-config {path} --force " + " ".join(f"--rig {r}" for r in lab.rigs)
                                    + ", and copy it to every host")
        return lab

    def save(self) -> None:
        assert self.path is not None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        body = json.dumps({"rigs": list(self.rigs), "passwords": self.passwords,
                           "router_password": self.router_password, "lease_secret": self.lease_secret}, indent=2)
        _write_private(self.path, body)
        _write_private(self.dictionary_path, "".join(f"{i}:{p}\n" for i, p in self.passwords.items()))

    @property
    def dictionary_path(self) -> Path:
        assert self.path is not None
        return self.path.with_suffix(".users")

    def credentials(self, identity: str) -> tuple[str, str]:
        if identity not in self.passwords:
            raise AccessConfigError(f"no identity {identity!r} in the lab file; known: {list(IDENTITIES)}")
        return identity, self.passwords[identity]

    def router_settings(self) -> dict[str, Any]:
        """The ``transport/auth/usrpwd`` and ``access_control`` settings of the lab's router."""
        return {"transport/auth/usrpwd": {"user": "router", "password": self.router_password,
                                          "dictionary_file": str(self.dictionary_path)},
                "access_control": access_control(self.rigs)}


class AccessConfigError(ValueError):
    """A lab access file that cannot be used."""

    user_facing = True


class StaleAccessFile(AccessConfigError):
    """An access file of an older helilab, without the credentials of identities added since; ``rigs``: its rigs."""

    def __init__(self, rigs: tuple[str, ...], message: str) -> None:
        super().__init__(message)
        self.rigs = rigs


def _write_private(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _keys(chunks: list[str], suffixes: tuple[str, ...], lab: tuple[str, ...] = ()) -> list[str]:
    """The keys ``suffixes`` of each rig chunk, and the lab's own keys ``lab``."""
    return [f"{ROOT}/{c}/{s}" for c in chunks for s in suffixes] + [f"{ROOT}/{LAB}/{s}" for s in lab]


def access_control(rigs: tuple[str, ...]) -> dict[str, Any]:
    """Zenoh's ``access_control`` block: deny by default, each identity only its :data:`GRANTS`.

    The rules are written per flow as the router sees them: a put *enters* from its publisher
    (ingress) and *leaves* to each subscriber (egress); a query enters from who asks and leaves
    to who answers, its reply the other way round.
    """
    replays = [f"{REPLAY_PREFIX}$*"]
    rules, policies = [], []
    for ident, g in GRANTS.items():
        chunks = replays if ident == "replay" else list(rigs) + (replays if ident in ON_REPLAYS else [])
        mine: list[str] = []

        def rule(name: str, messages: list[str], flows: list[str], keys: list[str]) -> None:
            if keys:
                rid = f"{ident}_{name}"
                rules.append({"id": rid, "messages": messages, "flows": flows, "permission": "allow",
                              "key_exprs": keys})
                mine.append(rid)

        rule("put", ["put"], ["ingress"], _keys(chunks, g.put))
        # a declared publisher sends only once it has heard of a matching subscriber, and a
        # declaration is allowed only where a rule's keys include its key: a subscriber of all
        # the rig's keys (``helilab/<rig>/**``, the recorder's) must be allowed too, or it would
        # hear no declared publisher that started before it (hearing of it allows no put)
        rule("interest", ["declare_subscriber"], ["egress"], _keys(chunks, g.put + (("**",) if g.put else ())))
        rule("receive", ["declare_subscriber"], ["ingress"], _keys(chunks, g.receive))
        rule("deliver", ["put"], ["egress"], _keys(chunks, g.receive))
        rule("ask", ["query"], ["ingress"], _keys(chunks, g.ask, g.lab_ask))
        rule("asked_reply", ["reply"], ["egress"], _keys(chunks, g.ask, g.lab_ask))
        rule("answer", ["declare_queryable"], ["ingress"], _keys(chunks, g.answer, g.lab_answer))
        rule("answered", ["query"], ["egress"], _keys(chunks, g.answer, g.lab_answer))
        rule("reply", ["reply"], ["ingress"], _keys(chunks, g.answer, g.lab_answer))
        rule("token", ["liveliness_token"], ["ingress"], _keys(chunks, g.token))
        if g.watch:
            alive = [f"{ROOT}/*/{t}" for t in WATCHED_TOKENS]
            rule("watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], alive)
            rule("seen", ["liveliness_token"], ["egress"], alive)
        policies.append({"rules": mine, "subjects": [f"as_{ident}"]})
    subjects = [{"id": f"as_{i}", "usernames": [i]} for i in GRANTS]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# --- a lab network: routers linked to routers ----------------------------------------------
LINK_MESSAGES = ("put", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                 "liveliness_query", "declare_liveliness_subscriber")


def router_zid(lab: LabAccess, host: str) -> str:
    """The Zenoh id of the lab router on ``host``: derived from the lab's router secret, so only who
    holds the access file can know it (16 bytes, hex)."""
    import hashlib
    import hmac

    digest = hmac.new(lab.router_password.encode(), f"router:{host}".encode(), hashlib.sha256).hexdigest()
    return digest[:32].lstrip("0") or "1"      # Zenoh refuses an id with leading zeros


def link_settings(lab: LabAccess, host: str, dials: tuple[str, ...] | list[str] = ()) -> dict[str, Any]:
    """The settings of the router on ``host`` in a lab network (:meth:`LabAccess.router_settings`
    and the links): it signs in to the routers it connects to as ``router`` (the connecting side
    of ``transport/auth/usrpwd``), accepts routers signing in as ``router``, and lets the lab's
    keys pass over both kinds of link. A router it dials (``dials``, by host) does not sign in
    to it, so that link is known by the dialled router's id (:func:`router_zid`)."""
    assert lab.path is not None
    users = lab.path.with_suffix(".routers.users")
    _write_private(users, "".join(f"{i}:{p}\n" for i, p in lab.passwords.items())
                   + f"router:{lab.router_password}\n")
    settings = lab.router_settings()
    settings["id"] = router_zid(lab, host)
    settings["transport/auth/usrpwd"] = {**settings["transport/auth/usrpwd"], "dictionary_file": str(users)}
    acl = settings["access_control"]
    chunks = list(lab.rigs) + [f"{REPLAY_PREFIX}$*", LAB]
    acl["rules"].append({"id": "router_link", "messages": list(LINK_MESSAGES), "flows": ["ingress", "egress"],
                         "permission": "allow", "key_exprs": [f"{ROOT}/{c}/**" for c in chunks]})
    subjects = [{"id": "as_router", "usernames": ["router"]}]
    if dials:
        subjects.append({"id": "as_dialled_router", "zids": [router_zid(lab, h) for h in dials]})
    acl["subjects"] += subjects
    acl["policies"].append({"rules": ["router_link"], "subjects": [s["id"] for s in subjects]})
    return settings
