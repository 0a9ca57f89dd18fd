"""Accounts, sign-in, invites, bookings and the audit trail in the lab's SQLite database."""

from __future__ import annotations

import sqlite3

import pytest

from backend.access.db import FAILED_LIMIT, MIGRATIONS, LabDB, Throttled
from backend.access.fields import FieldError
from backend.access.tokens import TokenError, lab_secret, make_invite, read_invite
from backend.cli import main


class Clock:
    def __init__(self, t: float = 1_800_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def db(tmp_path, clock):
    d = LabDB(tmp_path / "lab.db", clock=clock)
    d.add_user("alice", "student", "g1", "alice@example.org", "correct horse")
    d.add_user("tom", "ta", "", "", "ta password 1")
    yield d
    d.close()


def test_a_new_database_has_the_latest_schema_and_an_old_one_is_migrated(tmp_path):
    path = tmp_path / "old.db"
    con = sqlite3.connect(path)
    con.executescript(f"BEGIN; {MIGRATIONS[0]}; PRAGMA user_version = 1; COMMIT;")
    con.execute("INSERT INTO users (name, role, created) VALUES ('kept', 'student', 0)")
    con.commit()
    con.close()
    d = LabDB(path)
    assert d.version == len(MIGRATIONS)
    assert d.user("kept")["role"] == "student"
    d.add_booking("g1", "default", 10, 20, "test")      # a table of the second migration
    d.close()
    con = sqlite3.connect(path)
    con.execute(f"PRAGMA user_version = {len(MIGRATIONS) + 1}")
    con.commit()
    con.close()
    with pytest.raises(RuntimeError, match="newer"):
        LabDB(path)


def test_sign_in_gives_the_same_answer_for_a_wrong_name_and_a_wrong_password(db):
    assert db.authenticate("alice", "correct horse")["role"] == "student"
    assert db.authenticate("alice", "wrong horse") is None
    assert db.authenticate("nobody", "correct horse") is None


@pytest.mark.parametrize("name", ["alice", "nobody", "x" * 10_000, "'; DROP TABLE users; --"])
def test_every_sign_in_checks_one_hash_whether_the_name_exists_or_not(db, monkeypatch, name):
    """A wrong password for a known name and any password for an unknown one cost the same
    (one argon2 check), so the time a sign-in takes tells nobody which names exist."""
    import backend.access.db as dbmod

    checked = []
    real = dbmod.verify_password
    monkeypatch.setattr(dbmod, "verify_password", lambda stored, pw: checked.append(stored) or real(stored, pw))
    assert db.authenticate(name, "wrong horse") is None
    assert len(checked) == 1 and checked[0].startswith("$argon2id$")


def test_passwords_are_stored_hashed(db, tmp_path):
    raw = sqlite3.connect(tmp_path / "lab.db").execute("SELECT pw_hash FROM users WHERE name='alice'").fetchone()[0]
    assert raw.startswith("$argon2id$") and "correct horse" not in raw


@pytest.mark.parametrize("by", ["name", "client"])
def test_too_many_failures_in_a_minute_are_refused_for_a_minute(db, clock, by):
    for i in range(FAILED_LIMIT):
        name = "alice" if by == "name" else f"guess{i}"
        assert db.authenticate(name, "nope", client="10.0.0.9" if by == "client" else f"c{i}") is None
    with pytest.raises(Throttled):
        db.authenticate("alice" if by == "name" else "tom", "ta password 1" if by == "client" else "correct horse",
                        client="10.0.0.9" if by == "client" else "fresh")
    clock.t += 61
    assert db.authenticate("alice", "correct horse", client="10.0.0.9") is not None


def test_sessions_expire_and_end(db, clock):
    user = db.authenticate("alice", "correct horse")
    token = db.create_session(user["id"], ttl_s=3600)
    assert db.session_user(token)["name"] == "alice"
    assert db.session_user(token[:-1] + ("A" if token[-1] != "A" else "B")) is None     # tampered
    clock.t += 3601
    assert db.session_user(token) is None
    token = db.create_session(user["id"])
    assert db.end_session(token) and db.session_user(token) is None
    assert not db.end_session(token)


HOSTILE = ["'; DROP TABLE users; --", "a\" OR 1=1 --", "x" * 10_000, "", "ä" * 10, "bob\nalice", None, 3]


@pytest.fixture(scope="module")
def shared_db(tmp_path_factory):
    d = LabDB(tmp_path_factory.mktemp("hostile") / "lab.db")
    d.add_user("alice", "student", "g1", "", "correct horse")
    yield d
    d.close()


# an empty group or e-mail is allowed (none), so those two are not hostile there
CASES = [(f, v) for f in ("name", "group", "email", "role") for v in HOSTILE
         if not (f in ("group", "email") and v in ("", None))]


@pytest.mark.parametrize("field,value", CASES)
def test_hostile_text_in_any_field_is_refused_and_changes_nothing(shared_db, field, value):
    args = {"name": "carol", "role": "student", "group": "", "email": ""}
    args[field] = value
    before = shared_db.users()
    with pytest.raises(FieldError) as err:
        shared_db.add_user(args["name"], args["role"], args["group"], args["email"], "long enough pw")
    assert err.value.field == field
    assert shared_db.users() == before and shared_db.user("alice") is not None


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_names_never_sign_in_nor_raise(shared_db, name):
    assert shared_db.authenticate(name, "correct horse", client=f"c-{id(name)}") is None


def test_a_csv_import_with_bad_rows_imports_nothing_and_names_every_bad_row(db):
    rows = [{"name": "s1", "email": "s1@example.org", "group": "g2"},
            {"name": "bad name!", "email": "x@example.org", "group": "g2"},
            {"name": "s3", "email": "not an address", "group": "g2"},
            {"name": "alice", "email": "", "group": "g1"},
            {"name": "s1", "email": "", "group": "g2"}]
    with pytest.raises(FieldError) as err:
        db.import_users(rows)
    text = str(err.value)
    assert all(f"row {i}" in text for i in (2, 3, 4, 5)) and "row 1" not in text
    assert db.user("s1") is None
    assert db.import_users(rows[:1]) == 1 and db.user("s1")["grp"] == "g2"


def test_bookings_may_not_overlap_on_a_rig(db):
    db.add_booking("g1", "default", 100, 200, "tom")
    db.add_booking("g2", "default", 200, 300, "tom")          # back to back is fine
    db.add_booking("g2", "rig2", 150, 250, "tom")             # another rig is fine
    with pytest.raises(FieldError, match="booked by group 'g1'"):
        db.add_booking("g3", "default", 150, 160, "tom")
    with pytest.raises(FieldError):
        db.add_booking("g3", "default", 500, 400, "tom")
    assert [b["grp"] for b in db.bookings("default")] == ["g1", "g2"]


def test_invites_are_signed_expiring_and_one_time(db, tmp_path, clock):
    secret = lab_secret(tmp_path / "secret")
    assert (tmp_path / "secret").stat().st_mode & 0o777 == 0o600 and lab_secret(tmp_path / "secret") == secret
    token, claims = make_invite(secret, "g1", "default", clock.t, clock.t + 3600)
    db.record_invite(claims["jti"], "g1", "default", claims["from"], claims["to"])
    assert read_invite(secret, token, clock.t + 10)["group"] == "g1"
    body, sig = token.split(".")
    for bad in (body + "." + sig[::-1], body[:-2] + "xx." + sig, token + "x", "", "a.b.c", "." * 2000):
        with pytest.raises(TokenError):
            read_invite(secret, bad, clock.t + 10)
    with pytest.raises(TokenError, match="another lab"):
        read_invite(b"another lab's secret, 32 bytes!!", token, clock.t + 10)
    with pytest.raises(TokenError, match="expired"):
        read_invite(secret, token, clock.t + 3601)
    with pytest.raises(TokenError, match="not valid yet"):
        read_invite(secret, token, clock.t - 1)
    assert db.use_invite(claims["jti"]) and not db.use_invite(claims["jti"])


def test_the_audit_trail_filters_by_rig_user_and_time(db, clock):
    db.audit("alice", "default", "armed")
    clock.t += 10
    db.audit("tom", "default", "killed", {"why": "test"})
    db.audit("tom", "rig2", "lease_ended", {"why": "expired", "blob": "x" * 100_000})
    assert [e["action"] for e in db.audit_entries(rig="default")] == ["armed", "killed"]
    assert [e["action"] for e in db.audit_entries(user="tom")] == ["killed", "lease_ended"]
    assert [e["action"] for e in db.audit_entries(since=clock.t)] == ["killed", "lease_ended"]
    assert "truncated" in db.audit_entries(rig="rig2")[0]["detail"]


def test_the_users_commands(tmp_path, capsys, monkeypatch):
    dbp = str(tmp_path / "lab.db")
    monkeypatch.setattr("sys.stdin", __import__("io").StringIO("a good password\n"))
    assert main(["users", "add", "dora", "--role", "ta", "--group", "g9", "--password-stdin", "--lab-db", dbp]) == 0
    csv = tmp_path / "class.csv"
    csv.write_text("name,email,group\ns1,s1@example.org,g1\ns2,,g1\n")
    assert main(["users", "import", str(csv), "--lab-db", dbp]) == 0
    csv.write_text("name,email,group\ns3,,g1\nbad name,,g1\n")
    assert main(["users", "import", str(csv), "--lab-db", dbp]) == 2
    assert "row 2" in capsys.readouterr().err
    assert main(["users", "list", "--json", "--lab-db", dbp]) == 0
    import json

    listed = json.loads(capsys.readouterr().out)
    assert [u["name"] for u in listed] == ["dora", "s1", "s2"]
    assert LabDB(dbp).authenticate("dora", "a good password")["role"] == "ta"
    assert main(["book", "--group", "g1", "--rig", "default", "--from", "2026-12-15T10:00", "--to",
                 "2026-12-15T12:00", "--lab-db", dbp]) == 0
    assert main(["book", "--group", "g2", "--rig", "default", "--from", "2026-12-15T11:00", "--to",
                 "2026-12-15T13:00", "--lab-db", dbp]) == 2
    assert main(["invite", "--group", "g1", "--rig", "default", "--from", "2026-12-14T10:00", "--to",
                 "2030-12-14T10:00", "--lab-db", dbp]) == 0
    assert "?invite=" in capsys.readouterr().out
    assert main(["audit", "--lab-db", dbp]) == 0
    out = capsys.readouterr().out
    assert "user_added" in out and "users_imported" in out and "booked" in out


def test_production_hashing_is_argon2id_at_owasps_recommended_cost():
    from backend.access import passwords

    from argon2 import PasswordHasher

    stored = passwords.PRODUCTION.hash("correct horse")
    assert stored.startswith("$argon2id$v=19$m=19456,t=2,p=1$")
    assert passwords.PRODUCTION.verify(stored, "correct horse")
    assert passwords.PRODUCTION.check_needs_rehash(PasswordHasher().hash("x"))   # the old default: rehashed


def test_a_hash_at_another_cost_still_signs_in_and_is_rehashed_at_the_current_one(db, tmp_path):
    from argon2 import PasswordHasher

    from backend.access import passwords

    old = PasswordHasher(time_cost=3, memory_cost=2048, parallelism=2).hash("correct horse")
    db._db.execute("UPDATE users SET pw_hash = ? WHERE name = 'alice'", (old,))
    assert db.authenticate("alice", "correct horse")["name"] == "alice"
    raw = sqlite3.connect(tmp_path / "lab.db").execute("SELECT pw_hash FROM users WHERE name='alice'").fetchone()[0]
    assert raw != old and not passwords.needs_rehash(raw)
    assert db.authenticate("alice", "correct horse")["name"] == "alice"
