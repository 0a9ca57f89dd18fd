"""Hostile input in every field the lab's access takes: sign-in, join, hand_to, audit filters, tokens, invites,
CSV imports. Each gets a clear refusal, the database keeps every table and row, and the lab works on.

The lease authority runs in this process on the peer of an in-process pair of Zenoh sessions (with a
clock the tests move), and every request goes through its queryables, as a console's would: asked on the
peer itself, a hop shorter than from the client, for the hundreds of cases here.
"""

from __future__ import annotations

import json

import pytest

from backend.access.db import LabDB
from backend.access.service import AccessService, access_keys
from backend.access.tokens import make_invite
from backend.cli import main
from tests.access.conftest import FakeClock

AK = access_keys("default")
SECRET = b"a lab secret of thirty-two bytes"
SQL = ["'; DROP TABLE users; --", "\" OR 1=1 --", "ann' --", "x'); DELETE FROM sessions; --", "%", "_",
       "ann\x00", "\\"]
HOSTILE = SQL + ["x" * 10_000, "ä" * 5_000, "", None, 3, 1.5, True, [], {}, ["ann"], {"name": "ann"}]


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_pair):
    clock = FakeClock(1_800_000_000.0)            # the wall clock of the database, invites and leases alike
    db = LabDB(tmp_path_factory.mktemp("hostile") / "lab.db", clock=clock)
    db.add_user("ann", "student", "g1", "", "ann's password")
    db.add_user("tess", "ta", "", "", "tess's password")
    peer, _ = bus_pair
    svc = AccessService(peer, db, ["default"], SECRET, clock=clock, wall=clock)
    yield peer, db, clock
    svc.close()
    db.close()


def ask(session, key: str, body: dict | bytes) -> dict:
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    for reply in session.get(key, payload=data, timeout=5.0):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


def intact(db: LabDB) -> bool:
    """Both users, their tables, and a right password still signing in."""
    names = [u["name"] for u in db.users()]
    return names[:2] == ["ann", "tess"] and db.authenticate("ann", "ann's password", client="check") is not None


def refused(got: dict, codes: tuple[str, ...]) -> bool:
    return got.get("ok") is False and got["error"]["code"] in codes and 0 < len(got["error"]["message"]) <= 400


@pytest.mark.parametrize("field", ["name", "password", "client"])
@pytest.mark.parametrize("value", HOSTILE, ids=range(len(HOSTILE)))
def test_sign_in_fields(lab, field, value):
    s, db, clock = lab
    clock.t += 61                                            # out of the last case's failure window
    body = {"name": "ann", "password": "wrong password", "client": f"c{clock.t}", field: value}
    got = ask(s, AK["signin"], body)
    assert refused(got, ("signin", "malformed")), got
    assert intact(db)


@pytest.mark.parametrize("field", ["invite", "resume", "signout"])
@pytest.mark.parametrize("value", HOSTILE, ids=range(len(HOSTILE)))
def test_token_fields_of_sign_in(lab, field, value):
    s, db, _ = lab
    got = ask(s, AK["signin"], {field: value, "client": "t"})
    if field == "signout":                # signing out an unknown token is a quiet no-op
        assert got == {"ok": True} or refused(got, ("token", "malformed")), got
    else:
        assert refused(got, ("token", "malformed")), got
    assert intact(db)


@pytest.fixture
def tokens(lab):
    s, _, clock = lab
    clock.t += 61
    ann = ask(s, AK["signin"], {"name": "ann", "password": "ann's password", "client": f"a{clock.t}"})["token"]
    tess = ask(s, AK["signin"], {"name": "tess", "password": "tess's password", "client": f"t{clock.t}"})["token"]
    return ann, tess


REQUESTS = [("token", "ann", {"do": "join"}), ("do", "ann", {}), ("user", "tess", {"do": "hand_to"}),
            ("count", "ann", {"do": "browsers"}), ("seconds", "tess", {"do": "extend"})]
# a browser count of 3 and an extension by 3 or 1.5 s are no hostile input
REQUEST_CASES = [(f, w, e, i) for f, w, e in REQUESTS for i, v in enumerate(HOSTILE)
                 if not (f in ("count", "seconds") and type(v) in (int, float) and v in (3, 1.5))]


@pytest.mark.parametrize("field,who,extra,i", REQUEST_CASES)
def test_lease_request_fields(lab, tokens, field, who, extra, i):
    value = HOSTILE[i]
    s, db, _ = lab
    token = tokens[0] if who == "ann" else tokens[1]
    before = ask(s, AK["request"], {"token": tokens[1], "do": "audit"})["entries"]
    got = ask(s, AK["request"], {"token": token, **extra, field: value})
    assert refused(got, ("token", "malformed", "role")), got
    assert intact(db)
    after = ask(s, AK["request"], {"token": tokens[1], "do": "audit"})["entries"]
    assert not [e for e in after if e not in before and e["action"].startswith("lease_")]   # no lease moved


@pytest.mark.parametrize("value", SQL + ["x" * 10_000])
def test_audit_filters(lab, value, tmp_path, capsys):
    _, db, _ = lab
    n = len(db.audit_entries(limit=10_000))
    assert db.audit_entries(rig=value) == [] and db.audit_entries(user=value) == []
    assert len(db.audit_entries(limit=10_000)) == n
    dbp = str(tmp_path / "cli.db")
    LabDB(dbp).audit("ann", "default", "armed")
    assert main(["audit", "--lab-db", dbp, "--user", value]) == 0 and capsys.readouterr().out == ""
    assert main(["audit", "--lab-db", dbp, "--rig", value]) == 0 and capsys.readouterr().out == ""
    assert main(["audit", "--lab-db", dbp, "--since", value]) == 2
    assert "since" in capsys.readouterr().err
    assert main(["audit", "--lab-db", dbp]) == 0 and "armed" in capsys.readouterr().out


def test_expired_and_tampered_session_tokens(lab, tokens):
    s, _, clock = lab
    ann = tokens[0]
    for bad in (ann[:-1] + ("A" if ann[-1] != "A" else "B"), ann[::-1], ann + "x", ann.upper()):
        assert refused(ask(s, AK["signin"], {"resume": bad}), ("token",))
        assert refused(ask(s, AK["request"], {"token": bad, "do": "join"}), ("token",))
    assert ask(s, AK["signin"], {"resume": ann})["ok"] is True
    clock.t += 12 * 3600 + 1
    assert refused(ask(s, AK["signin"], {"resume": ann}), ("token",))
    assert refused(ask(s, AK["request"], {"token": ann, "do": "join"}), ("token",))


def test_expired_tampered_foreign_and_reused_invites(lab):
    s, db, clock = lab
    token, claims = make_invite(SECRET, "g7", "default", clock.t, clock.t + 3600)
    db.record_invite(claims["jti"], "g7", "default", claims["from"], claims["to"])
    body, sig = token.split(".")
    other, oclaims = make_invite(SECRET, "g7", "rig2", clock.t, clock.t + 3600)
    foreign, _ = make_invite(b"another lab's secret of 32 bytes", "g7", "default", clock.t, clock.t + 3600)
    for bad in (body + "." + sig[::-1], body[:-2] + "AA." + sig, token + "x", foreign, other):
        assert refused(ask(s, AK["signin"], {"invite": bad}), ("token",)), bad
    first = ask(s, AK["signin"], {"invite": token, "client": "guest"})
    assert first["ok"] is True and first["user"]["grp"] == "g7"
    assert refused(ask(s, AK["signin"], {"invite": token}), ("token",))           # one time only
    late, lclaims = make_invite(SECRET, "g7", "default", clock.t - 7200, clock.t - 3600)
    db.record_invite(lclaims["jti"], "g7", "default", lclaims["from"], lclaims["to"])
    got = ask(s, AK["signin"], {"invite": late})
    assert refused(got, ("token",)) and "expired" in got["error"]["message"]


CSV_CASES = {
    "sql in names": "name,email,group\ns1,,g1\n\"'; DROP TABLE users; --\",,g1\nann' --,,g1\n",
    "10 kB name": "name,email,group\ns1,,g1\n" + "x" * 10_000 + ",,g1\n",
    "10 kB e-mail and group": "name,email,group\ns1,,g1\ns2," + "e" * 10_000 + "@x.org,g1\ns3,,"
                              + "g" * 10_000 + "\n",
    "sql in e-mail": "name,email,group\ns1,,g1\ns2,\"a'@b.org; DROP TABLE users\",g1\n",
    "no name column": "email,group\ns1@x.org,g1\n",
    "duplicate": "name,email,group\ns1,,g1\ns1,,g1\n",
    "existing user": "name,email,group\ns1,,g1\nann,,g1\n",
}


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_a_csv_import_with_bad_rows_names_each_and_imports_nothing(case, tmp_path, capsys):
    dbp = str(tmp_path / "lab.db")
    LabDB(dbp).add_user("ann", "student", "g1")
    csv = tmp_path / "class.csv"
    csv.write_text(CSV_CASES[case])
    assert main(["users", "import", str(csv), "--lab-db", dbp]) == 2
    err = capsys.readouterr().err
    bad_rows = [i for i, line in enumerate(CSV_CASES[case].splitlines()[1:], start=1)
                if not line.startswith(("s1,", "s1@"))] or [1]
    if case == "duplicate":
        bad_rows = [2]
    assert "nothing imported" in err and all(f"row {i}" in err for i in bad_rows), err
    assert len(err) < 2000                                 # a 10 kB value is shortened, not echoed
    assert [u["name"] for u in LabDB(dbp).users()] == ["ann"]
