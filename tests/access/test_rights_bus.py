"""The table of rights against a real ``helilab router --lab-config``: every identity, every key of
the table, allowed and denied, in a few batches (every session opened once, every put, query and
token at once, one wait for what must not arrive); and the issue's attack, a read-only identity
asking a flying rig's configuration to change with the public epoch, refused by the router and by
the backend's own configuration service.

Each identity has two sessions, one that writes and one that reads: a session hears its own puts
and answers its own queries without the router, which would prove nothing.
"""

from __future__ import annotations

import contextlib
import json
import time

import pytest
import zenoh

from backend.access.acl import IDENTITIES, LabAccess
from backend.access.rights import RIGHTS, lease_key
from backend.bus.commands import LeaseCheck
from backend.bus.keys import ROOT, RigKeys
from backend.bus.session import open_session
from backend.runtime.service import ConfigService, serve_config
from tests.labproc import router as start_router
from tests.labproc import stop
from tests.runtime.test_config_input import ImmediateLoop

RIG = "default"
K = RigKeys(RIG)
SETTLE_S = 1.0             # declarations reach the router and the other sessions
QUERY_S = 2.0              # a query no one may answer: given this long, all at once
ON_RIG = [r for r in RIGHTS if not r.lab]


def key_of(right) -> str:
    return f"{ROOT}/lab/{right.key}" if right.lab else K.key(right.key)


def may(who: str, ids: tuple[str, ...]) -> bool:
    """Whether ``who`` is among ``ids`` on a lab rig (the replay identity has rights on replay rigs only)."""
    return who in ids and who != "replay"


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    path = tmp_path_factory.mktemp("lab") / "access.json"
    access = LabAccess.create(path, [RIG])
    router, endpoint = start_router("--lab-config", str(path))
    yield access, endpoint
    stop(router)


@pytest.fixture(scope="module")
def sessions(lab):
    """(writers, readers): one session of each identity for each side, opened once."""
    access, endpoint = lab
    with contextlib.ExitStack() as stack:
        def open_as(who: str) -> zenoh.Session:
            return stack.enter_context(open_session("client", connect=[endpoint], auth=access.credentials(who)))
        yield {w: open_as(w) for w in IDENTITIES}, {w: open_as(w) for w in IDENTITIES}


def test_every_identity_puts_and_receives_exactly_what_the_table_says(sessions):
    tx, rx = sessions
    puts = [r for r in ON_RIG if r.kind == "put"]
    got: set[tuple[str, str, str]] = set()               # (reader, key, writer)
    subs = [rx[w].declare_subscriber(key_of(r), lambda s, w=w: got.add((w, *s.payload.to_bytes().decode().split("|"))))
            for w in IDENTITIES for r in puts]
    time.sleep(SETTLE_S)
    for r in puts:
        for w in IDENTITIES:                             # every identity tries every put
            tx[w].put(key_of(r), f"{r.key}|{w}".encode())
    time.sleep(SETTLE_S)                                 # once, for every denial
    for s in subs:
        s.undeclare()
    wrong = []
    for r in puts:
        for writer in IDENTITIES:
            for reader in IDENTITIES:
                want = may(writer, r.writers) and may(reader, r.readers)
                if ((reader, r.key, writer) in got) != want:
                    wrong.append(f"{writer} -> {r.key} -> {reader}: {'missing' if want else 'let through'}")
    assert wrong == [], "\n".join(wrong)


def test_every_identity_asks_and_answers_exactly_what_the_table_says(sessions):
    tx, rx = sessions
    queries = [r for r in RIGHTS if r.kind == "query"]
    qs = [rx[w].declare_queryable(key_of(r), lambda q, w=w: q.reply(q.key_expr, w.encode()))
          for w in IDENTITIES for r in queries]
    time.sleep(SETTLE_S)
    pending = [(asker, r, tx[asker].get(key_of(r), target=zenoh.QueryTarget.ALL, timeout=QUERY_S,
                                        consolidation=zenoh.ConsolidationMode.NONE))
               for asker in IDENTITIES for r in queries]       # all at once: one wait for the denials
    answered = {(asker, r.key): sorted(x.ok.payload.to_bytes().decode() for x in replies if x.ok is not None)
                for asker, r, replies in pending}
    for q in qs:
        q.undeclare()
    wrong = []
    for asker, r, _ in pending:
        want = sorted(w for w in IDENTITIES if may(asker, r.writers) and may(w, r.readers))
        if answered[(asker, r.key)] != want:
            wrong.append(f"{asker} asks {r.key}: answered by {answered[(asker, r.key)]}, should be {want}")
    assert wrong == [], "\n".join(wrong)


def _seen(rx: dict[str, zenoh.Session], tokens: list) -> dict[tuple[str, str], bool]:
    pending = [(w, r, rx[w].liveliness().get(key_of(r), timeout=QUERY_S)) for w in IDENTITIES for r in tokens]
    return {(w, r.key): any(x.ok is not None for x in replies) for w, r, replies in pending}


def test_only_the_tables_holders_hold_a_token_and_only_its_watchers_see_it(sessions):
    tx, rx = sessions
    tokens = [r for r in ON_RIG if r.kind == "token"]
    forged = [tx[w].liveliness().declare_token(key_of(r)) for r in tokens for w in IDENTITIES if not may(w, r.writers)]
    time.sleep(SETTLE_S)
    seen_forged = _seen(rx, tokens)
    for t in forged:
        t.undeclare()
    held = [tx[w].liveliness().declare_token(key_of(r)) for r in tokens for w in IDENTITIES if may(w, r.writers)]
    time.sleep(SETTLE_S)
    seen = _seen(rx, tokens)
    for t in held:
        t.undeclare()
    assert [k for k, v in seen_forged.items() if v] == []          # nobody sees a forged token
    assert seen == {(w, r.key): may(w, r.readers) for w in IDENTITIES for r in tokens}


# --- the attack -------------------------------------------------------------------
@pytest.fixture
def flying_rig(lab, default_design):
    """The backend's own configuration service (its queryables, its lease check) under the lab's
    router, signed in as the backend, the lease heard: what a flying rig answers."""
    access, endpoint = lab
    svc = ConfigService(default_design, ImmediateLoop(), None, lambda obj: None)
    svc.lease = LeaseCheck(access.lease_secret, RIG)
    epoch = 12
    svc.lease.heard(json.dumps({"state": "leased", "operator": "ann", "epoch": epoch}).encode())
    with open_session("client", connect=[endpoint], auth=access.credentials("backend")) as be:
        queryables = serve_config(be, K, svc)
        time.sleep(SETTLE_S)
        yield svc, epoch
        for q in queryables:
            q.undeclare()


def _ask(session: zenoh.Session, key: str, body: dict) -> list[dict]:
    return [json.loads((r.ok or r.err).payload.to_bytes())
            for r in session.get(key, payload=json.dumps(body).encode(), timeout=QUERY_S)]


@pytest.mark.parametrize("who", ["observer", "recorder"])
def test_a_read_only_identity_cannot_retune_a_flying_rig_with_the_public_epoch(lab, flying_rig, who):
    access, endpoint = lab
    svc, epoch = flying_rig
    attack = {"set": {"mode": "pd"}, "epoch": epoch}
    with open_session("client", connect=[endpoint], auth=access.credentials(who)) as s:
        on_config = _ask(s, K.config, attack)            # it may read config: the backend refuses the set
        on_set = _ask(s, K.config_set, attack)           # it may not ask config/set: the router drops it
        read = _ask(s, K.config, {})
    assert len(on_config) == 1 and on_config[0]["ok"] is False and on_config[0]["error"]["code"] == "malformed"
    assert on_set == []
    assert read and read[0]["ok"] is True and read[0]["config"]["mode"] != "pd"
    assert svc.control.sent == [] and svc.version == 0               # nothing applied


def test_the_console_changes_it_only_with_the_leases_key(lab, flying_rig):
    access, endpoint = lab
    svc, epoch = flying_rig
    with open_session("client", connect=[endpoint], auth=access.credentials("console")) as co:
        public = _ask(co, K.config_set, {"set": {"mode": "pd"}, "epoch": epoch})
        assert [r["error"]["code"] for r in public] == ["no_lease"] and svc.version == 0
        keyed = _ask(co, K.config_set, {"set": {"mode": "pd"}, "epoch": epoch,
                                        "lease": lease_key(access.lease_secret, RIG, epoch)})
    assert keyed[0]["ok"] is True and keyed[0]["config"]["mode"] == "pd" and svc.version == 1
