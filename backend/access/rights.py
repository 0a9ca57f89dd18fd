"""Who may write and who may read each key of the lab: one table, from which the router's rules come.

Every key a rig (``helilab/<rig>/...``) or the lab (``helilab/lab/...``) uses is one :class:`Right`:
its kind (a ``put``, a ``query``, a liveliness ``token``), who may write it (put it, ask it, hold
the token), who may read it (receive it, answer it, see the token), whether a write needs the
rig's current lease, and what it is. :data:`~backend.access.acl.GRANTS`, one
:class:`Grants` per identity, is derived from it (:func:`derive_grants`), and the router's
``access_control`` from those (:func:`backend.access.acl.access_control`). :func:`markdown`
prints the table as the docs' access control page shows it (``python -m backend.access.rights``); a test keeps the
two the same.

A write that needs the lease carries the lease's ``epoch`` and its key (:func:`lease_key`):
the epoch orders leases and is public on ``access/lease``; the key, which only the lab file's
lease secret makes, is the credential. The lease authority gives it to the lease's operator
alone, and the rig (its backend, its recorder) accepts such a write only when both match.
The router already keeps every write to its writers; the lease keeps a lease-needing one to
the operator among them (a console serves every user of its rig).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from backend.bus.commands import lease_key
from backend.bus.keys import LAB_SUFFIXES, SUFFIXES

__all__ = ["IDENTITIES", "ON_REPLAYS", "RIGHTS", "Grants", "Right", "derive_grants", "lease_key", "markdown"]

IDENTITIES = ("backend", "plant", "console", "recorder", "replay", "observer", "access", "camera", "lobby",
              "replays")
KINDS = ("put", "query", "token")
EVERYONE_HEARS = ("console", "recorder", "observer")   # who receives every put of a rig
ON_REPLAYS = ("console", "recorder", "observer", "lobby")   # who has its rights on replay rigs too
WATCHERS = ON_REPLAYS + ("access",)     # who sees the rigs' liveliness tokens (the lease authority: cameras)
BACKEND = ("backend", "replay")                        # what a backend puts, a replay puts for its rig
GROUPS = {"cmd/*": "cmd/"}                             # one grant for every row under a prefix (the intake's subscriber)


@dataclass(frozen=True)
class Right:
    """One key: ``key`` its suffix after ``helilab/<rig>/`` (``lab``: after ``helilab/lab/``),
    ``kind`` one of :data:`KINDS`, ``writers`` who put, ask or hold it, ``readers`` who receive,
    answer or see it, ``lease`` whether a write must carry the current lease."""

    key: str
    kind: str
    writers: tuple[str, ...]
    readers: tuple[str, ...]
    lease: bool = False
    what: str = ""
    lab: bool = False


def _put(key: str, writers: tuple[str, ...], readers: tuple[str, ...] = (), lease: bool = False,
         what: str = "") -> Right:
    """A put every one of :data:`EVERYONE_HEARS` receives, and ``readers`` too."""
    return Right(key, "put", writers, tuple(dict.fromkeys(readers + EVERYONE_HEARS)), lease, what)


RIGHTS: tuple[Right, ...] = (
    _put("telemetry", BACKEND, what="every tick (the recorder keeps each one)"),
    _put("telemetry/batch", BACKEND, ("camera", "lobby"),
         what="the same ticks, 25 batches a second (the console, the lobby and the test camera follow it)"),
    _put("status", BACKEND, ("access",), what="10 Hz: armed, faults, mode"),
    _put("health", BACKEND, ("lobby",), what="1 Hz: the loop's timing"),
    _put("event", BACKEND, what="faults, arm and kill, rejected commands"),
    _put("config/changed", BACKEND, what="each applied configuration"),
    _put("io/volts", ("backend",), ("plant",), what="the plant I/O protocol: volts in"),
    _put("io/encoders", ("plant",), ("backend",), what="the plant I/O protocol: counts out"),
    _put("cmd/joystick", ("console",), ("backend",), True, "the stick, and its heartbeat"),
    _put("cmd/reference", ("console",), ("backend",), True, "reference entries by name"),
    _put("cmd/arm", ("console",), ("backend",), True, "clear latched faults, drive"),
    _put("cmd/manoeuvre", ("console", "access"), ("backend",), True,
         "take off, land, cancel (the lease authority lands a rig between users)"),
    _put("cmd/kill", ("console", "access", "lobby"), ("backend",), False, "0 V, latched until arm: anyone's who may"),
    _put("record/cmd", ("console",), ("recorder",), True, "start or stop a recording"),
    _put("record/status", ("recorder",), ("access",), what="recording, file; the audit trail follows it"),
    _put("replay/cmd", ("console",), ("replay",), what="pause, seek, speed of a replay"),
    _put("replay/status", ("replay",), what="a replay's time, speed"),
    _put("access/lease", ("access",), ("backend", "lobby"), what="the lease: state, operator, epoch"),
    _put("access/event", ("access",), ("lobby",), what="each audit entry"),
    _put("camera/image", ("camera", "replay"), what="the camera's frames (a replay's recorded ones)"),
    _put("camera/status", ("camera",), what="the camera's state"),
    Right("config", "query", ("console", "recorder", "observer"), BACKEND, what="read the active configuration"),
    Right("config/set", "query", ("console",), BACKEND, True, "apply a configuration (a replay refuses every one)"),
    Right("design", "query", ("console", "observer"), BACKEND, what="preview a configuration, nothing applied"),
    Right("calibration", "query", ("console",), ("backend",), True,
          "the calibration wizard (reading its state needs no lease)"),
    Right("record/files", "query", ("console", "lobby", "replays"), ("recorder",), what="list and fetch recordings"),
    Right("access/signin", "query", ("console", "lobby"), ("access",), what="sign in, resume, sign out"),
    Right("access/request", "query", ("console", "lobby", "replays"), ("access",),
          what="join, leave, lease_key, a TA's actions"),
    Right("alive", "token", BACKEND, WATCHERS, what="present while the rig's loop runs"),
    Right("camera/alive", "token", ("camera",), WATCHERS, what="present while the rig's camera runs"),
    *(Right(sfx, "query", ("lobby",), ("replays",), what=f"the replay service: {sfx.split('/')[-1]}", lab=True)
      for sfx in LAB_SUFFIXES.values()),
)


@dataclass(frozen=True)
class Grants:
    """What an identity may do, as key suffixes after ``helilab/<rig>/``."""

    put: tuple[str, ...] = ()
    receive: tuple[str, ...] = ()
    ask: tuple[str, ...] = ()
    answer: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch: bool = False            # see liveliness tokens (which rigs are alive)
    lab_ask: tuple[str, ...] = ()      # the lab's own keys, as suffixes after ``helilab/lab/``
    lab_answer: tuple[str, ...] = ()


def _grouped(keys: list[str], kind_rows: list[Right], everything: bool) -> tuple[str, ...]:
    """``keys`` as grants: all of a kind's rows as ``**`` (where ``everything``), all rows under a
    :data:`GROUPS` prefix as its one wildcard."""
    if everything and kind_rows and set(keys) == {r.key for r in kind_rows}:
        return ("**",)
    out = list(keys)
    for wildcard, prefix in GROUPS.items():
        under = [r.key for r in kind_rows if r.key.startswith(prefix)]
        if under and set(under) <= set(out):
            first = out.index(under[0])
            out = [k for k in out if k not in under]
            out.insert(min(first, len(out)), wildcard)
    return tuple(out)


def derive_grants(rights: tuple[Right, ...] = RIGHTS) -> dict[str, Grants]:
    """Each identity's :class:`Grants`, from ``rights`` (every identity named must be one of :data:`IDENTITIES`)."""
    for r in rights:
        unknown = set(r.writers + r.readers) - set(IDENTITIES)
        if r.kind not in KINDS or unknown:
            raise ValueError(f"{r.key}: kind {r.kind!r}, unknown identities {sorted(unknown)}")
    rig = [r for r in rights if not r.lab]
    puts, queries = [r for r in rig if r.kind == "put"], [r for r in rig if r.kind == "query"]
    out = {}
    for who in IDENTITIES:
        out[who] = Grants(
            put=_grouped([r.key for r in puts if who in r.writers], puts, False),
            receive=_grouped([r.key for r in puts if who in r.readers], puts, True),
            ask=tuple(r.key for r in queries if who in r.writers),
            answer=tuple(r.key for r in queries if who in r.readers),
            token=tuple(r.key for r in rig if r.kind == "token" and who in r.writers),
            watch=any(r.kind == "token" and who in r.readers for r in rig),
            lab_ask=tuple(r.key for r in rights if r.lab and who in r.writers),
            lab_answer=tuple(r.key for r in rights if r.lab and who in r.readers))
    return out


def watched_tokens(rights: tuple[Right, ...] = RIGHTS) -> tuple[str, ...]:
    """The liveliness tokens a watching identity sees, on every rig."""
    return tuple(r.key for r in rights if r.kind == "token" and not r.lab)


# --- the table as the docs show it -------------------------------------------------------------
WRITE_WORDS = {"put": "put", "query": "ask", "token": "hold"}
READ_WORDS = {"put": "receive", "query": "answer", "token": "see"}


def _names(who: tuple[str, ...]) -> str:
    if set(EVERYONE_HEARS) <= set(who):
        rest = [w for w in who if w not in EVERYONE_HEARS]
        return ", ".join(["console, recorder, observer", *rest])
    return ", ".join(who) or "—"


def _row(r: Right) -> str:
    key = f"`helilab/lab/{r.key}`" if r.lab else f"`{r.key}`"
    return (f"| {key} | {r.kind} | {WRITE_WORDS[r.kind]}: {_names(r.writers)} | "
            f"{READ_WORDS[r.kind]}: {_names(r.readers)} | {'yes' if r.lease else '—'} | {r.what} |")


def _cell(keys: tuple[str, ...]) -> str:
    if keys == ("**",):
        return "everything"
    return ", ".join(k.replace("*", "\\*") for k in keys) or "—"


def markdown(rights: tuple[Right, ...] = RIGHTS) -> str:
    """The table of rights and, derived from it, what each identity may do (markdown, as the docs have it)."""
    lines = ["| key | kind | who writes | who reads | needs the lease | what |", "|---|---|---|---|---|---|"]
    lines += [_row(r) for r in rights]
    lines += ["", "| identity | puts | receives | asks | answers | liveliness |", "|---|---|---|---|---|---|"]
    for who, g in derive_grants(rights).items():
        ask = _cell(g.ask) if not g.lab_ask else ", ".join(
            [*(x for x in [_cell(g.ask)] if g.ask), *(f"`helilab/lab/{k}`" for k in g.lab_ask)])
        answer = _cell(g.answer) if not g.lab_answer else ", ".join(
            [*(x for x in [_cell(g.answer)] if g.answer), *(f"`helilab/lab/{k}`" for k in g.lab_answer)])
        live = ", ".join([*(f"holds `{t}`" for t in g.token), *(["sees the tokens"] if g.watch else [])]) or "—"
        lines.append(f"| `{who}` | {_cell(g.put)} | {_cell(g.receive)} | {ask} | {answer} | {live} |")
    return "\n".join(lines) + "\n"


def unknown_keys(rights: tuple[Right, ...] = RIGHTS) -> list[str]:
    """Rows naming a key :mod:`backend.bus.keys` does not know (a typo would grant a key nobody
    uses); the lease authority's queryables are named by :mod:`backend.access.service`."""
    known = set(SUFFIXES.values()) | {"access/signin", "access/request"}
    return [r.key for r in rights if r.key not in (set(LAB_SUFFIXES.values()) if r.lab else known)]


if __name__ == "__main__":
    sys.stdout.write(markdown())
