"""The lab's database: accounts, sign-in sessions, failed attempts, invites, bookings, the audit trail.

SQLite (the standard library's ``sqlite3``), one file, its schema versioned by ``PRAGMA
user_version`` and migrated forward on open. This is the only module that writes SQL: every
statement is parameterised, every value was checked by :mod:`backend.access.fields` first,
so another SQL server could replace SQLite here alone.

Times are seconds since the epoch (UTC), stored as REAL. Session tokens are stored as their
SHA-256 only, so a copy of the database signs nobody in.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import re
import secrets
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any, Iterable

from backend.access.fields import FieldError, check_email, check_group, check_name, check_role
from backend.access.passwords import hash_password, needs_rehash, verify_password
from backend.errors import LabError

SESSION_TTL_S = 12 * 3600
FAILED_LIMIT, FAILED_WINDOW_S = 5, 60.0
MAX_DETAIL = 16_384      # bytes of JSON per audit entry

MIGRATIONS: tuple[str, ...] = (
    # 1: accounts, sessions, failed attempts, the audit trail
    """
    CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, email TEXT NOT NULL DEFAULT '',
                        grp TEXT NOT NULL DEFAULT '', role TEXT NOT NULL, pw_hash TEXT NOT NULL DEFAULT '',
                        created REAL NOT NULL);
    CREATE TABLE sessions (token_sha TEXT PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id),
                           created REAL NOT NULL, expires REAL NOT NULL, ended REAL);
    CREATE TABLE failed (key TEXT NOT NULL, t REAL NOT NULL);
    CREATE INDEX failed_key ON failed (key, t);
    CREATE TABLE audit (id INTEGER PRIMARY KEY, t REAL NOT NULL, user TEXT NOT NULL, rig TEXT NOT NULL,
                        action TEXT NOT NULL, detail TEXT NOT NULL DEFAULT '{}');
    CREATE INDEX audit_t ON audit (t);
    """,
    # 2: one-time invites and bookings
    """
    CREATE TABLE invites (jti TEXT PRIMARY KEY, grp TEXT NOT NULL, rig TEXT NOT NULL, t_from REAL NOT NULL,
                          t_to REAL NOT NULL, used REAL);
    CREATE TABLE bookings (id INTEGER PRIMARY KEY, grp TEXT NOT NULL, rig TEXT NOT NULL, t_from REAL NOT NULL,
                           t_to REAL NOT NULL, created_by TEXT NOT NULL, created REAL NOT NULL);
    CREATE INDEX bookings_rig ON bookings (rig, t_from);
    """,
    # 3: the index of every recorded session, from every rig of the lab
    """
    CREATE TABLE recordings (id INTEGER PRIMARY KEY, rig TEXT NOT NULL, file TEXT NOT NULL,
                             operator TEXT NOT NULL DEFAULT '', grp TEXT NOT NULL DEFAULT '', epoch INTEGER,
                             start REAL NOT NULL, duration_s REAL, size INTEGER, messages INTEGER,
                             faults TEXT NOT NULL DEFAULT '[]', indexed REAL NOT NULL, UNIQUE (rig, file));
    CREATE INDEX recordings_operator ON recordings (operator, start);
    CREATE INDEX recordings_start ON recordings (start);
    """,
)
RECORDING_FILE = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,62}-[0-9]{8}-[0-9]{6}-[0-9]{3}(-[0-9]{1,4})?\.mcap$")
FAULT_NAME = re.compile(r"^[a-z_]{1,32}$")
MAX_FAULTS = 16
MAX_SIZE = 1 << 44          # bytes of one recording (16 TiB)
MAX_DURATION_S = 30 * 86400.0


class Throttled(LabError, RuntimeError):
    """Too many failed sign-ins for a name or a client: refused for a while (code ``throttled``)."""

    code = "throttled"


def _sha(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def _unknown_user_hash() -> str:
    """A hash of a random password at the current cost, checked when a name is unknown."""
    return hash_password(secrets.token_urlsafe(24))


class LabDB:
    """The database at ``path`` (created and migrated on open); safe to share between threads."""

    def __init__(self, path: str | Path, clock=time.time) -> None:
        self.path, self.clock = Path(path), clock
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._lock = threading.RLock()
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._migrate()
        _unknown_user_hash()        # made now: the first unknown name must not cost a second hash

    # --- schema -------------------------------------------------------------------------
    @property
    def version(self) -> int:
        return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        have = self.version
        if have > len(MIGRATIONS):
            raise RuntimeError(f"{self.path}: schema version {have} is newer than this helilab "
                               f"({len(MIGRATIONS)}); upgrade helilab")
        for number, script in enumerate(MIGRATIONS[have:], start=have + 1):
            self._db.executescript(f"BEGIN; {script}; PRAGMA user_version = {number}; COMMIT;")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # --- accounts -----------------------------------------------------------------------
    def add_user(self, name: str, role: str, group: str = "", email: str = "", password: str | None = None) -> int:
        name, role, group, email = check_name(name), check_role(role), check_group(group), check_email(email)
        pw = hash_password(password) if password is not None else ""
        with self._lock:
            try:
                cur = self._db.execute("INSERT INTO users (name, email, grp, role, pw_hash, created) "
                                       "VALUES (?, ?, ?, ?, ?, ?)", (name, email, group, role, pw, self.clock()))
            except sqlite3.IntegrityError:
                raise FieldError("name", f"{name!r} exists already") from None
        return int(cur.lastrowid)

    def import_users(self, rows: Iterable[dict[str, Any]], role: str = "student") -> int:
        """Add every row (``name``, ``email``, ``group``) or none: all errors are raised together."""
        checked, errors, seen = [], [], set()
        for i, row in enumerate(rows, start=1):
            try:
                name = check_name(row.get("name"))
                if name in seen or self.user(name) is not None:
                    raise FieldError("name", f"{name!r} exists already")
                seen.add(name)
                checked.append((name, check_email(row.get("email", "")), check_group(row.get("group", ""))))
            except FieldError as exc:
                errors.append(f"row {i}: {exc}")
        if errors:
            raise FieldError("import", "nothing imported; " + "; ".join(errors))
        role = check_role(role)
        now = self.clock()
        with self._lock:
            self._db.execute("BEGIN")
            try:
                self._db.executemany("INSERT INTO users (name, email, grp, role, created) VALUES (?, ?, ?, ?, ?)",
                                     [(n, e, g, role, now) for n, e, g in checked])
                self._db.execute("COMMIT")
            except sqlite3.Error:
                self._db.execute("ROLLBACK")
                raise
        return len(checked)

    def set_password(self, name: str, password: str) -> None:
        pw = hash_password(password)
        with self._lock:
            cur = self._db.execute("UPDATE users SET pw_hash = ? WHERE name = ?", (pw, check_name(name)))
        if cur.rowcount == 0:
            raise FieldError("name", f"no user {name!r}")

    def user(self, name: str) -> dict[str, Any] | None:
        try:
            name = check_name(name)
        except FieldError:
            return None
        with self._lock:
            row = self._db.execute("SELECT id, name, email, grp, role FROM users WHERE name = ?", (name,)).fetchone()
        return dict(row) if row else None

    def users(self) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute("SELECT id, name, email, grp, role, pw_hash != '' AS has_password "
                                    "FROM users ORDER BY name").fetchall()
        return [dict(r) for r in rows]

    # --- sign-in ------------------------------------------------------------------------
    def _failures(self, key: str, now: float) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM failed WHERE key = ? AND t > ?",
                                    (key, now - FAILED_WINDOW_S)).fetchone()[0])

    def authenticate(self, name: str, password: str, client: str = "") -> dict[str, Any] | None:
        """The user when name and password match, else None (the same for a wrong name or password).

        More than :data:`FAILED_LIMIT` failures within a minute for the name or the client raise
        :class:`Throttled` until the window has passed.
        """
        now = self.clock()
        keys = [f"name:{str(name)[:80]}"] + ([f"client:{client[:200]}"] if client else [])
        with self._lock:                 # the lock is never held while hashing: other requests go on
            self._db.execute("DELETE FROM failed WHERE t < ?", (now - FAILED_WINDOW_S,))
            if any(self._failures(k, now) >= FAILED_LIMIT for k in keys):
                raise Throttled("too many failed sign-ins: try again in a minute")
            row = None
            try:
                row = self._db.execute("SELECT id, name, email, grp, role, pw_hash FROM users WHERE name = ?",
                                       (check_name(name),)).fetchone()
            except FieldError:
                pass
        # an unknown name costs the same hash as a known one: the time taken tells nobody which names exist
        stored = row["pw_hash"] if row is not None and row["pw_hash"] else _unknown_user_hash()
        if not verify_password(stored, password) or row is None:
            with self._lock:
                self._db.executemany("INSERT INTO failed (key, t) VALUES (?, ?)", [(k, now) for k in keys])
            return None
        if needs_rehash(row["pw_hash"]):
            fresh = hash_password(password)
            with self._lock:
                self._db.execute("UPDATE users SET pw_hash = ? WHERE id = ? AND pw_hash = ?",
                                 (fresh, row["id"], row["pw_hash"]))
        return {k: row[k] for k in ("id", "name", "email", "grp", "role")}

    def create_session(self, user_id: int, ttl_s: float = SESSION_TTL_S) -> str:
        """A fresh random session token for the user (kept as its hash), valid ``ttl_s``."""
        token = secrets.token_urlsafe(32)
        now = self.clock()
        with self._lock:
            self._db.execute("INSERT INTO sessions (token_sha, user_id, created, expires) VALUES (?, ?, ?, ?)",
                             (_sha(token), int(user_id), now, now + ttl_s))
        return token

    def session_user(self, token: str) -> dict[str, Any] | None:
        """The signed-in user of a token still valid (not expired, not ended), else None."""
        if not isinstance(token, str) or not 16 <= len(token) <= 128:
            return None
        with self._lock:
            row = self._db.execute(
                "SELECT u.id, u.name, u.email, u.grp, u.role FROM sessions s JOIN users u ON u.id = s.user_id "
                "WHERE s.token_sha = ? AND s.ended IS NULL AND s.expires > ?", (_sha(token), self.clock())).fetchone()
        return dict(row) if row else None

    def end_session(self, token: str) -> bool:
        if not isinstance(token, str) or len(token) > 128:
            return False
        with self._lock:
            cur = self._db.execute("UPDATE sessions SET ended = ? WHERE token_sha = ? AND ended IS NULL",
                                   (self.clock(), _sha(token)))
        return cur.rowcount > 0

    # --- invites and bookings -----------------------------------------------------------
    def record_invite(self, jti: str, group: str, rig: str, t_from: float, t_to: float) -> None:
        with self._lock:
            self._db.execute("INSERT INTO invites (jti, grp, rig, t_from, t_to) VALUES (?, ?, ?, ?, ?)",
                             (jti, check_group(group), check_name(rig, "rig"), t_from, t_to))

    def use_invite(self, jti: str) -> bool:
        """Mark a one-time invite used; False when unknown or used before."""
        with self._lock:
            cur = self._db.execute("UPDATE invites SET used = ? WHERE jti = ? AND used IS NULL", (self.clock(), jti))
        return cur.rowcount > 0

    def add_booking(self, group: str, rig: str, t_from: float, t_to: float, by: str) -> int:
        group, rig = check_group(group) or check_name(group, "group"), check_name(rig, "rig")
        if not (t_to > t_from):
            raise FieldError("to", "a booking must end after it starts")
        with self._lock:
            clash = self._db.execute("SELECT grp FROM bookings WHERE rig = ? AND t_from < ? AND t_to > ?",
                                     (rig, t_to, t_from)).fetchone()
            if clash:
                raise FieldError("from", f"rig {rig!r} is booked by group {clash['grp']!r} then")
            cur = self._db.execute("INSERT INTO bookings (grp, rig, t_from, t_to, created_by, created) "
                                   "VALUES (?, ?, ?, ?, ?, ?)", (group, rig, t_from, t_to, by, self.clock()))
        return int(cur.lastrowid)

    def bookings(self, rig: str | None = None, after: float = 0.0) -> list[dict[str, Any]]:
        q, args = "SELECT id, grp, rig, t_from, t_to, created_by FROM bookings WHERE t_to > ?", [after]
        if rig:
            q, args = q + " AND rig = ?", args + [rig]
        with self._lock:
            return [dict(r) for r in self._db.execute(q + " ORDER BY t_from", args).fetchall()]

    # --- the index of recorded sessions -------------------------------------------------
    def index_recording(self, rig: str, file: str, start: float, **facts: Any) -> None:
        """Add a session to the index or complete its row: a fact not known (None, or an empty
        operator or group) never replaces one already written."""
        row = check_recording(rig, file, start, **facts)
        with self._lock:
            self._db.execute(
                "INSERT INTO recordings (rig, file, operator, grp, epoch, start, duration_s, size, messages, faults, "
                "indexed) VALUES (:rig, :file, :operator, :grp, :epoch, :start, :duration_s, :size, :messages, "
                ":faults, :now) ON CONFLICT (rig, file) DO UPDATE SET "
                "operator = CASE WHEN excluded.operator != '' THEN excluded.operator ELSE operator END, "
                "grp = CASE WHEN excluded.grp != '' THEN excluded.grp ELSE grp END, "
                "epoch = COALESCE(excluded.epoch, epoch), duration_s = COALESCE(excluded.duration_s, duration_s), "
                "size = COALESCE(excluded.size, size), messages = COALESCE(excluded.messages, messages), "
                "faults = CASE WHEN excluded.faults != '[]' THEN excluded.faults ELSE faults END, "
                "indexed = excluded.indexed", {**row, "now": self.clock()})

    def recordings(self, viewer: dict[str, Any], rig: str | None = None, since: float | None = None,
                   limit: int = 200) -> list[dict[str, Any]]:
        """The sessions ``viewer`` (a user: ``name``, ``role``) may see, newest first: a student
        only those recorded under their own leases, a teaching assistant or admin every one."""
        role, name = viewer.get("role"), viewer.get("name")
        q, args = ("SELECT rig, file, operator, grp, epoch, start, duration_s, size, messages, faults "
                   "FROM recordings WHERE 1 = 1"), []
        if role not in ("ta", "admin"):
            if not isinstance(name, str) or not name:
                return []
            q, args = q + " AND operator = ?", args + [name]
        if rig:
            q, args = q + " AND rig = ?", args + [rig]
        if since is not None:
            q, args = q + " AND start >= ?", args + [float(since)]
        with self._lock:
            rows = self._db.execute(q + " ORDER BY start DESC, id DESC LIMIT ?",
                                    args + [max(1, min(int(limit), 10_000))]).fetchall()
        out = [dict(r) for r in rows]
        for r in out:
            r["faults"] = json.loads(r["faults"])
        return out

    def indexed_files(self, rig: str) -> set[str]:
        with self._lock:
            return {r[0] for r in self._db.execute("SELECT file FROM recordings WHERE rig = ?", (rig,))}

    # --- audit trail --------------------------------------------------------------------
    def audit(self, user: str, rig: str, action: str, detail: dict[str, Any] | None = None) -> None:
        text = json.dumps(detail or {}, separators=(",", ":"), default=str)
        if len(text) > MAX_DETAIL:
            text = json.dumps({"truncated": text[:MAX_DETAIL - 64]})
        with self._lock:
            self._db.execute("INSERT INTO audit (t, user, rig, action, detail) VALUES (?, ?, ?, ?, ?)",
                             (self.clock(), str(user)[:80], str(rig)[:80], str(action)[:40], text))

    def audit_entries(self, rig: str | None = None, user: str | None = None, since: float | None = None,
                      limit: int = 200) -> list[dict[str, Any]]:
        q, args = "SELECT t, user, rig, action, detail FROM audit WHERE 1 = 1", []
        for col, val in (("rig", rig), ("user", user)):
            if val:
                q, args = q + f" AND {col} = ?", args + [val]
        if since is not None:
            q, args = q + " AND t >= ?", args + [since]
        with self._lock:
            rows = self._db.execute(q + " ORDER BY id DESC LIMIT ?", args + [max(1, min(int(limit), 10_000))])
            out = [dict(r) for r in rows.fetchall()]
        for r in out:
            r["detail"] = json.loads(r["detail"])
        return out[::-1]


def _number(value: Any, field: str, lo: float, hi: float, integer: bool = False) -> float | int | None:
    """None stays None (not known); anything else must be a finite number in [lo, hi]."""
    if value is None:
        return None
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(value) or not lo <= value <= hi:
        raise FieldError(field, f"must be {'an integer' if integer else 'a number'} in [{lo:g}, {hi:g}], "
                                f"got {str(value)[:40]!r}")
    return value


def check_recording(rig: Any, file: Any, start: Any, operator: Any = "", group: Any = "", epoch: Any = None,
                    duration_s: Any = None, size: Any = None, messages: Any = None,
                    faults: Any = ()) -> dict[str, Any]:
    """One index row, every field checked (they arrive from the bus): a recorder's file name only."""
    if not isinstance(file, str) or not RECORDING_FILE.fullmatch(file):
        raise FieldError("file", f"is not a recording's file name (<rig>-YYYYmmdd-HHMMSS-mmm.mcap): {str(file)[:80]!r}")
    rig = check_name(rig, "rig")
    if not file.startswith(rig + "-"):
        raise FieldError("file", f"{file!r} is not a recording of rig {rig!r}")
    if not isinstance(faults, (list, tuple)) or len(faults) > MAX_FAULTS or \
            not all(isinstance(f, str) and FAULT_NAME.fullmatch(f) for f in faults):
        raise FieldError("faults", f"must be at most {MAX_FAULTS} fault names, got {str(faults)[:80]!r}")
    return {"rig": rig, "file": file, "operator": check_name(operator, "operator") if operator else "",
            "grp": check_group(group), "epoch": _number(epoch, "epoch", -1, 2**62, True),
            "start": _number(start, "start", 0.0, 1e11), "duration_s": _number(duration_s, "duration_s", 0.0, MAX_DURATION_S),
            "size": _number(size, "size", 0, MAX_SIZE, True), "messages": _number(messages, "messages", 0, 2**62, True),
            "faults": json.dumps(sorted(set(faults)))}


def default_data_dir() -> Path:
    """The lab's data folder: ``$HELILAB_DATA``, else ``$XDG_DATA_HOME/helilab`` (``~/.local/share``);
    one rule for the database and the camera's key (:func:`backend.bus.camera.data_dir`)."""
    from backend.bus.camera import data_dir

    return data_dir()
