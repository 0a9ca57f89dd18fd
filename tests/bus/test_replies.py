"""The bus's one reply vocabulary: error replies, asking and serving, on two peers in this process.

One peer listens on loopback and serves, the other connects and asks; no router is needed.
The code table is the documentation's (its error codes page): both are read here and compared.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest

from backend.bus.messages import MAX_QUERY_BYTES, MessageError
from backend.bus.replies import (
    LabError,
    NoAnswer,
    Raw,
    answer,
    ask,
    ask_sample,
    error_reply,
    serve,
)
from backend.bus.session import open_session
from backend.errors import CODES
from tests.docs.texts import everything, page
from tests.labproc import free_port, wait_for

ROOT = Path(__file__).resolve().parents[2]
KEY = "helilab/test/replies"


@pytest.fixture(scope="module")
def peers():
    """(server, asker): two peer sessions, the server's listener bound for the whole module."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with open_session("peer", listen=[ep]) as server, open_session("peer", connect=[ep]) as asker:
        wait_for(lambda: any(True for _ in asker.info.peers_zid()), 10, "the two peers to meet")
        yield server, asker


def handler(body: dict) -> dict:
    """Echoes ``body``; ``refuse`` raises a refusal, ``bug`` an unexpected error, ``raw`` answers bytes."""
    if "refuse" in body:
        raise LabError("not today", "when", "role")
    if "bug" in body:
        raise ZeroDivisionError("division by zero")
    if "raw" in body:
        return Raw(b"\x00\x01", json.dumps({"n": 2}).encode())
    return {"ok": True, "echo": body}


@pytest.fixture(scope="module")
def served(peers):
    server, asker = peers
    q = serve(server, KEY, handler, "test", max_depth=4, finite=True)
    wait_for(lambda: _answers(asker), 10, "the queryable to be reachable")
    yield asker
    q.undeclare()


def _answers(session) -> bool:
    try:
        return ask(session, KEY, {}, timeout=1.0)["ok"] is True
    except NoAnswer:
        return False


def raw_reply(session, payload: bytes) -> tuple[bool, dict]:
    """(ok, JSON) of the one reply to ``payload``, read without the functions under test."""
    replies = list(session.get(KEY, payload=payload, timeout=5.0))
    assert len(replies) == 1
    r = replies[0]
    return r.ok is not None, json.loads((r.ok or r.err).payload.to_bytes())


def test_an_answer_comes_back_decoded(served):
    assert ask(served, KEY, {"x": [1, 2]}, who="the test service") == {"ok": True, "echo": {"x": [1, 2]}}


def test_a_refusal_raises_its_code_field_and_message(served):
    with pytest.raises(LabError) as err:
        ask(served, KEY, {"refuse": 1})
    assert (err.value.code, err.value.field, err.value.message) == ("role", "when", "not today")
    ok, body = raw_reply(served, b'{"refuse": 1}')
    assert not ok and body == {"ok": False, "error": {"code": "role", "field": "when", "message": "not today"}}


def test_an_unexpected_error_is_answered_internal(served, caplog):
    with pytest.raises(LabError) as err:
        ask(served, KEY, {"bug": 1})
    assert err.value.code == "internal" and "ZeroDivisionError" in err.value.message
    assert any("test request failed" in r.getMessage() for r in caplog.records)


def test_a_raw_answer_keeps_its_bytes_and_attachment(served):
    sample = ask_sample(served, KEY, {"raw": 1})
    assert sample.payload.to_bytes() == b"\x00\x01" and json.loads(sample.attachment.to_bytes()) == {"n": 2}


@pytest.mark.parametrize("payload, says", [
    (b"x" * (MAX_QUERY_BYTES + 1), "exceeds"),                  # too big
    (b"not json", "not JSON"),
    (b"\xff\xfe", "not JSON"),
    (b"[1, 2]", "must be a JSON object"),                       # wrong type
    (b'"text"', "must be a JSON object"),
    (b'{"a": ' + b"[" * 10 + b"]" * 10 + b"}", "deeper than 4"),
    (b'{"a": NaN}', "finite"),
    (b'{"a": ' + b"9" * 400 + b"}", "float range"),
])
def test_a_hostile_payload_gets_the_one_error_shape(served, payload, says):
    ok, body = raw_reply(served, payload)
    assert not ok and set(body) == {"ok", "error"} and body["ok"] is False
    assert set(body["error"]) == {"code", "field", "message"} and body["error"]["code"] == "malformed"
    assert says in body["error"]["message"]
    assert ask(served, KEY, {"still": True})["echo"] == {"still": True}     # and the queryable keeps answering


def test_nobody_answering_is_a_timeout_naming_who(peers):
    _, asker = peers
    with pytest.raises(NoAnswer) as err:
        ask(asker, "helilab/test/nobody", {}, timeout=0.5, who="the missing service")
    assert err.value.code == "timeout" and "the missing service did not answer" in err.value.message
    with pytest.raises(ValueError):
        ask(asker, KEY, {}, timeout=0.0)


@pytest.mark.parametrize("reply, code", [
    (lambda q: q.reply(q.key_expr, b"[1]"), "reply"),                       # an answer that is no object
    (lambda q: q.reply(q.key_expr, b"{no"), "reply"),
    (lambda q: q.reply_err(b"gibberish"), "reply"),                         # an error that is no JSON
    (lambda q: q.reply_err(b'{"error": {"code": "busy", "message": "later"}}'), "busy"),   # the old shape
    (lambda q: q.reply(q.key_expr, b'{"ok": false, "error": {"code": "token", "message": "m"}}'), "token"),
])
def test_a_reply_that_breaks_the_wire_is_a_lab_error(peers, reply, code):
    server, asker = peers
    key = "helilab/test/odd"
    q = server.declare_queryable(key, reply)
    try:
        wait_for(lambda: list(asker.get(key, timeout=1.0)) != [], 10, "the odd queryable")
        with pytest.raises(LabError) as err:
            ask(asker, key, {}, timeout=5.0)
        assert err.value.code == code
    finally:
        q.undeclare()


def test_answer_is_the_same_reply_without_a_bus():
    ok, data, att = answer(b'{"refuse": 1}', handler, "test")
    assert not ok and att is None and json.loads(data) == error_reply(LabError("not today", "when", "role"))
    ok, data, _ = answer(b"", handler, "test")
    assert ok and json.loads(data) == {"ok": True, "echo": {}}


def test_error_codes_come_from_the_table():
    with pytest.raises(ValueError):
        LabError("x", code="no_such_code")
    with pytest.raises(TypeError):
        type("Odd", (LabError,), {"code": "no_such_code"})
    assert MessageError("m").code == "malformed" and LabError.decoded("newer", "m").code == "newer"


def _readme_table() -> dict[str, str]:
    """The documentation's table of error codes (its reference page): code -> meaning."""
    text = page("reference/error-codes.md")
    head = "| code | meaning |\n|---|---|\n"
    assert text.count(head) == 1
    rows = text[text.index(head) + len(head):].split("\n\n", 1)[0].splitlines()
    return dict(re.fullmatch(r"\| `(\w+)` \| (.+) \|", row).groups() for row in rows)


def test_the_readmes_table_is_the_code_table():
    assert _readme_table() == CODES


# the documentation's lists of the codes one key refuses with: each starts at the anchor, ends at its sentence
LISTS = ("error codes: `non_finite`", "{`code`, `field`, `message`}:\n`malformed`", "errors `name`",
         "`error` {`code` (`no_lease`")


@pytest.mark.parametrize("anchor", LISTS)
def test_every_code_the_readme_lists_is_in_the_table(anchor):
    text = everything()
    assert anchor in text
    sentence = re.split(r"\.\s|\|", text[text.index(anchor):], maxsplit=1)[0]
    named = set(re.findall(r"`(\w+)`", sentence)) - {"code", "field", "message", "error", "t"}
    assert named and named <= set(CODES), named - set(CODES)


def _codes_raised_in_source() -> set[str]:
    """Every literal ``code="..."`` given to an error, and every literal first argument of the
    errors whose first argument is their code."""
    by_position = {"DesignError", "CalibrationError", "RecordFilesError"}
    found: set[str] = set()
    for path in [*(ROOT / "backend").rglob("*.py"), *(ROOT / "app").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            name = getattr(node.func, "id", getattr(node.func, "attr", ""))
            if not name.endswith("Error"):
                continue
            found |= {k.value.value for k in node.keywords if k.arg == "code" and isinstance(k.value, ast.Constant)}
            if name in by_position and node.args and isinstance(node.args[0], ast.Constant):
                found.add(node.args[0].value)
            if name == "ConfigError" and len(node.args) > 2 and isinstance(node.args[2], ast.Constant):
                found.add(node.args[2].value)
    return found


def test_every_code_the_source_raises_is_in_the_table():
    raised = _codes_raised_in_source()
    assert {"role", "replay", "busy", "no_lease", "unstable", "non_finite"} <= raised   # the scan finds them
    assert raised <= set(CODES), raised - set(CODES)
