"""Signed, expiring, one-time invite tokens for a class without accounts, and the lab's secret.

An invite is ``<payload>.<signature>``: the payload is base64url JSON (``jti``, ``group``,
``rig``, ``from``, ``to``), the signature HMAC-SHA256 over it with the lab's secret (32 random
bytes in a file only its owner can read). A token is accepted once (its ``jti`` is marked used
in the database), within its time window, and only untampered.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
from pathlib import Path
from typing import Any

from backend.access.fields import FieldError, check_group, check_name
from backend.errors import LabError

MAX_TOKEN = 1024


class TokenError(LabError, ValueError):
    """A token that is malformed, tampered with, expired or used (code ``token``)."""

    code = "token"


def lab_secret(path: str | Path) -> bytes:
    """The secret at ``path``, created (mode 0600) on first use."""
    path = Path(path)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(secrets.token_bytes(32))
    data = path.read_bytes()
    if len(data) < 32:
        raise TokenError(f"{path}: the lab secret is too short; delete it to make a new one")
    return data


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def make_invite(secret: bytes, group: str, rig: str, t_from: float, t_to: float) -> tuple[str, dict[str, Any]]:
    """A signed invite for ``group`` on ``rig`` valid from ``t_from`` to ``t_to`` [epoch s]."""
    if not t_to > t_from:
        raise FieldError("to", "an invite must end after it starts")
    claims = {"jti": secrets.token_urlsafe(12), "group": check_group(group) or check_name(group, "group"),
              "rig": check_name(rig, "rig"), "from": float(t_from), "to": float(t_to)}
    body = _b64(json.dumps(claims, separators=(",", ":")).encode())
    sig = _b64(hmac.new(secret, body.encode(), hashlib.sha256).digest())
    return f"{body}.{sig}", claims


def read_invite(secret: bytes, token: str, now: float) -> dict[str, Any]:
    """The claims of a valid invite (signature and time window checked; use is checked by the db)."""
    if not isinstance(token, str) or len(token) > MAX_TOKEN or token.count(".") != 1:
        raise TokenError("not an invite token")
    body, sig = token.split(".")
    want = _b64(hmac.new(secret, body.encode(), hashlib.sha256).digest())
    if not hmac.compare_digest(sig, want):
        raise TokenError("the invite's signature does not match: it was altered or is from another lab")
    try:
        claims = json.loads(_unb64(body))
        t_from, t_to = float(claims["from"]), float(claims["to"])
        check_name(claims["rig"], "rig")
        if not isinstance(claims["jti"], str) or not 8 <= len(claims["jti"]) <= 64:
            raise ValueError("jti")
    except (ValueError, KeyError, TypeError):
        raise TokenError("the invite's content is malformed") from None
    if now < t_from:
        raise TokenError("the invite is not valid yet")
    if now > t_to:
        raise TokenError("the invite has expired")
    return claims
