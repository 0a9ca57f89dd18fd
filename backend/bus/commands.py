"""Bounded JSON parsing of everything that arrives from outside: commands and queries.

Every payload is checked before any work is done on it: its size, its nesting depth, and
every number in it (an integer beyond the float range, and for commands NaN or infinity, are
refused while the text is parsed). Nothing here raises anything but :class:`MessageError`, so
a parser running on a Zenoh thread can never raise into the loop.

=========  ==========  =====  =================  ============================================
payload    max bytes   depth  non-finite         what it parses to
=========  ==========  =====  =================  ============================================
command    4096        4      refused            :class:`Command` (joystick, reference, arm,
                                                 kill, manoeuvre) or :class:`Rejected`
query      65536       8      kept (the config   a dict (``config`` and ``design`` queryables)
                              says non_finite)
=========  ==========  =====  =================  ============================================

Where leases are enforced a write that needs the lease carries its ``epoch`` and its ``lease``
key (:func:`lease_key`, which only the lab's lease secret makes): the epoch orders leases and is
public on ``access/lease``, the key is the credential. :class:`LeaseCheck` is the rig's side of
that: the expected key, made once per epoch heard, and the check of one write.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from dataclasses import dataclass, field
from typing import Any

from backend.bus.messages import MessageError, parse_bounded, parse_manoeuvre
from backend.control.manoeuvres import NAMES as MANOEUVRES

MAX_COMMAND_BYTES = 4096
MAX_COMMAND_DEPTH = 4
MAX_CLIENT_CHARS = 64
COMMANDS = ("joystick", "reference", "arm", "kill", "manoeuvre")
LEASE_KEY_CHARS = 32          # a lease key: hex, this long
MAX_LEASE_KEY_CHARS = 64      # what a payload's ``lease`` may be at most before it is even compared


@dataclass(frozen=True)
class Command:
    """A command that parsed: ``kind`` from :data:`COMMANDS`, its values, and who sent it."""

    kind: str
    sender: str = ""
    x: float = 0.0
    y: float = 0.0
    held: bool = False
    entries: dict[str, float] = field(default_factory=dict)
    name: str = ""                  # a manoeuvre's name
    epoch: int | None = None        # the lease the sender holds (required where leases are enforced)
    lease: str | None = None        # that lease's key (:func:`lease_key`), required with the epoch


@dataclass(frozen=True)
class Rejected:
    """A command that did not parse, and why: ``code`` is one of :data:`backend.errors.CODES`."""

    kind: str
    error: str
    code: str = "malformed"


def _number(obj: dict, key: str, what: str, lo: float, hi: float) -> float:
    if key not in obj:
        raise MessageError(f"{what}: missing {key!r}")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MessageError(f"{what}: {key!r} must be a finite number, got {str(v)[:40]}")
    if not lo <= v <= hi:
        raise MessageError(f"{what}: {key!r} = {v:.6g} is outside [{lo}, {hi}]")
    return float(v)


def _epoch(obj: dict, what: str) -> int | None:
    e = obj.get("epoch")
    if e is None:
        return None
    if isinstance(e, bool) or not isinstance(e, int) or not 0 <= e < 2**53:
        raise MessageError(f"{what}: 'epoch' must be a non-negative integer")
    return e


def _lease(obj: dict, what: str) -> str | None:
    key = obj.get("lease")
    if key is None:
        return None
    if not isinstance(key, str) or len(key) > MAX_LEASE_KEY_CHARS or not key.isascii():
        raise MessageError(f"{what}: 'lease' must be a lease key of at most {MAX_LEASE_KEY_CHARS} characters")
    return key


def _client(obj: dict, what: str) -> str:
    c = obj.get("client", "")
    if not isinstance(c, str) or len(c) > MAX_CLIENT_CHARS:
        raise MessageError(f"{what}: 'client' must be a string of at most {MAX_CLIENT_CHARS} characters")
    return c


LEASE_KEY_SUFFIX = "access/lease"


def lease_epoch(data: bytes) -> int | None:
    """The epoch of a lease message (``access/lease``, from the lease authority); None if malformed."""
    try:
        obj = parse_bounded(data, "lease", 65536, 4, finite=True)
        return _epoch(obj, "lease")
    except MessageError:
        return None


def lease_key(secret: str, rig: str, epoch: int) -> str:
    """The key of lease ``epoch`` on ``rig``: HMAC-SHA256 of both under the lab's lease secret, hex,
    the first :data:`LEASE_KEY_CHARS` characters. Only who holds the secret (the lease authority, the
    rig's backend and recorder) can make it; the authority gives it to the lease's operator alone."""
    msg = f"lease:{rig}:{int(epoch)}".encode()
    return hmac.new(secret.encode(), msg, hashlib.sha256).hexdigest()[:LEASE_KEY_CHARS]


class LeaseCheck:
    """The lease one rig obeys: the epoch last heard on ``access/lease`` and its expected key.

    :meth:`heard` runs on the lease subscriber's thread and makes the key once per new epoch (one
    assignment of a tuple: safe to read from another thread); :meth:`refusal` is the check of one
    write, cheap enough for the loop's tick. Before any lease is heard every write is refused.
    """

    def __init__(self, secret: str, rig: str) -> None:
        self.secret, self.rig = secret, rig
        self.current: tuple[int, str] | None = None      # (epoch, its key)

    @property
    def epoch(self) -> int:
        """The epoch in force, -1 before the first lease was heard."""
        cur = self.current
        return cur[0] if cur is not None else -1

    def heard(self, data: bytes) -> None:
        """An ``access/lease`` message: a new epoch gets its key, a malformed message changes nothing."""
        epoch = lease_epoch(data)
        cur = self.current
        if epoch is not None and (cur is None or cur[0] != epoch):
            self.current = (epoch, lease_key(self.secret, self.rig, epoch))

    def refusal(self, epoch: Any, key: Any) -> str:
        """Why a write carrying ``epoch`` and ``key`` is refused, or ``""`` if it holds the lease."""
        cur = self.current
        if cur is None:
            return "no lease was heard yet"
        if isinstance(epoch, bool) or epoch != cur[0]:
            return f"it carries epoch {str(epoch)[:20]}, the rig's lease is {cur[0]}"
        if not isinstance(key, str) or not key.isascii() or len(key) > MAX_LEASE_KEY_CHARS:
            return "it carries no lease key (the operator's console gets it from the lease authority)"
        if not hmac.compare_digest(key, cur[1]):
            return f"its lease key is not lease {cur[0]}'s"
        return ""


def parse_command(kind: str, data: bytes, reference: dict[str, tuple[float, float]],
                  source: str = "") -> Command | Rejected:
    """Parse one command; never raises.

    Parameters
    ----------
    kind : the key's last chunk (``joystick``, ``reference``, ``arm``, ``kill``)
    data : the payload, untrusted
    reference : name -> (lo, hi) of every reference entry a command may carry
    source : the sender's Zenoh source id, when the sample carried one

    Returns
    -------
    Command or Rejected
        The sender is ``source`` and the payload's optional ``client`` string, joined by ``/``.
    """
    try:
        if kind not in COMMANDS:
            raise MessageError(f"unknown command {kind[:40]!r}")
        obj = parse_bounded(data, kind, MAX_COMMAND_BYTES, MAX_COMMAND_DEPTH, finite=True)
        sender = "/".join(s for s in (source, _client(obj, kind)) if s)
        epoch, lease = _epoch(obj, kind), _lease(obj, kind)
        if kind == "joystick":
            unknown = set(obj) - {"x", "y", "held", "client", "epoch", "lease"}
            if unknown:
                raise MessageError(f"joystick: unknown entries {sorted(unknown)[:4]}")
            held = obj.get("held")
            if not isinstance(held, bool):
                raise MessageError("joystick: 'held' is required, true or false")
            return Command("joystick", sender, _number(obj, "x", kind, -1.0, 1.0),
                           _number(obj, "y", kind, -1.0, 1.0), held, epoch=epoch, lease=lease)
        if kind == "reference":
            names = set(obj) - {"client", "epoch", "lease"}
            unknown = names - set(reference)
            if unknown:
                raise MessageError(f"reference: unknown entries {sorted(unknown)[:4]}; known: {list(reference)}")
            if not names:
                raise MessageError("reference: no entry given")
            return Command("reference", sender,
                           entries={k: _number(obj, k, kind, *reference[k]) for k in sorted(names)},
                           epoch=epoch, lease=lease)
        if kind == "manoeuvre":
            return Command("manoeuvre", sender, name=parse_manoeuvre(data, MANOEUVRES), epoch=epoch, lease=lease)
        return Command(kind, sender, epoch=epoch, lease=lease)
    except MessageError as exc:
        return Rejected(kind, str(exc), exc.code)
    except Exception as exc:          # a parser bug: still a rejection, never an escape
        return Rejected(kind, f"{kind}: unparseable ({type(exc).__name__})")
