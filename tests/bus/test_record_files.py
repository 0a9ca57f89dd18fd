"""The console's client for the recorder's files: names, formats, and replies that break the wire."""

from __future__ import annotations

import json

import pytest

from backend.bus.messages import to_json
from backend.bus.record_files import (CHUNK_BYTES, RecordFilesError, check_recording_name, fetch_file, files_key,
                                      list_files)
from tests.labproc import pair

GOOD = ["default-20261214-223000-123.mcap", "default-20261214-223000-123-2.mcap"]
BAD = ["../default-20261214-223000-123.mcap", "/etc/passwd", "default-20261214-223000-123.mcap/..",
       "other-20261214-223000-123.mcap", "default-20261214-223000-123.mcap\x00.txt", "default.mcap",
       "default-20261214-223000-123.MCAP", "x" * 10_000, "", None, 3, ["a"],
       "default-20261214-223000-123.mcap\n", "sub/default-20261214-223000-123.mcap"]


@pytest.mark.parametrize("name", GOOD)
def test_the_recorders_own_names_pass(name):
    assert check_recording_name(name, "default") == name


@pytest.mark.parametrize("name", BAD)
def test_anything_else_is_refused_before_it_is_sent(name):
    with pytest.raises(RecordFilesError) as err:
        check_recording_name(name, "default")
    assert err.value.code == "name"


@pytest.fixture(scope="module")
def bus():
    """The test's client session, on an in-process peer (no router process: none is under test)."""
    with pair() as (_, s, _):
        yield s


class Fake:
    """A queryable answering ``record/files`` with whatever a test puts in ``reply``."""

    def __init__(self, session, reply):
        self.reply, self.asked = reply, []
        self.q = session.declare_queryable(files_key("default"), self._on)

    def _on(self, query):
        body = json.loads(query.payload.to_bytes())
        self.asked.append(body)
        kind, payload, att = self.reply(body)
        if kind == "err":
            query.reply_err(payload)
        else:
            query.reply(files_key("default"), payload, attachment=att)

    def close(self):
        self.q.undeclare()


def chunks(data: bytes, chunk: int = CHUNK_BYTES):
    def reply(body):
        o = body["offset"]
        part = data[o:o + chunk]
        return "ok", part, to_json({"name": body["fetch"], "format": body["format"], "offset": o,
                                    "next": o + len(part), "total": len(data)})
    return reply


def test_a_file_arrives_whole_in_bounded_chunks(bus):
    data = bytes(range(256)) * (3 * CHUNK_BYTES // 256 + 100)
    fake = Fake(bus, chunks(data))
    try:
        assert fetch_file(bus, "default", GOOD[0], "mcap", timeout=30) == data
        assert [b["offset"] for b in fake.asked] == [0, CHUNK_BYTES, 2 * CHUNK_BYTES, 3 * CHUNK_BYTES]
        with pytest.raises(RecordFilesError, match="more than"):
            fetch_file(bus, "default", GOOD[0], "mcap", max_bytes=len(data) - 1)
    finally:
        fake.close()


def test_a_pending_export_is_asked_for_again(bus):
    n = {"asks": 0}

    def reply(body):
        n["asks"] += 1
        if n["asks"] < 3:
            return "ok", b"", to_json({"pending": True})
        return chunks(b"zipped")(body)
    fake = Fake(bus, reply)
    try:
        assert fetch_file(bus, "default", GOOD[0], "csv", timeout=30) == b"zipped"
        assert n["asks"] == 3
    finally:
        fake.close()


@pytest.mark.parametrize("reply", [
    lambda b: ("ok", b"x" * 10, to_json({"offset": 0, "next": 5, "total": 10})),          # next != offset + len
    lambda b: ("ok", b"x" * 10, to_json({"offset": 3, "next": 13, "total": 20})),         # not the asked offset
    lambda b: ("ok", b"", to_json({"offset": 0, "next": 0, "total": 10})),                # no progress
    lambda b: ("ok", b"x" * 10, None),                                                    # no header
    lambda b: ("ok", b"x" * 10, b"not json"),
    lambda b: ("ok", b"x" * 10, to_json({"offset": 0, "next": 10.5, "total": 10})),
    lambda b: ("ok", b"x" * (CHUNK_BYTES + 1), to_json({"offset": 0, "next": CHUNK_BYTES + 1,
                                                        "total": CHUNK_BYTES + 1})),      # an oversized chunk
])
def test_a_reply_that_breaks_the_wire_is_an_error(bus, reply):
    fake = Fake(bus, reply)
    try:
        with pytest.raises(RecordFilesError) as err:
            fetch_file(bus, "default", GOOD[0], "mcap", timeout=10)
        assert err.value.code == "reply"
    finally:
        fake.close()


@pytest.mark.parametrize("files,ok", [
    ([{"name": GOOD[0], "size": 10, "start": 1.8e9, "duration_s": 3.5, "operator": "ann", "group": "g1",
       "epoch": 3, "faults": ["killed"], "recording": False}], True),
    ([{"name": GOOD[0], "size": "10"}], False),
    ([{"name": GOOD[0], "size": 10, "start": 1.8e9, "duration_s": 3.5, "operator": "ann", "group": "g1",
       "epoch": True, "faults": [], "recording": False}], False),
    ("not a list", False),
])
def test_a_listing_is_checked_entry_by_entry(bus, files, ok):
    fake = Fake(bus, lambda b: ("ok", json.dumps({"files": files}).encode(), None))
    try:
        if ok:
            assert list_files(bus, "default")[0]["operator"] == "ann"
        else:
            with pytest.raises(RecordFilesError):
                list_files(bus, "default")
    finally:
        fake.close()


def test_a_refusal_names_its_code_and_no_recorder_is_a_timeout(bus):
    fake = Fake(bus, lambda b: ("err", to_json({"error": {"code": "busy", "message": "still recording"}}), None))
    try:
        with pytest.raises(RecordFilesError, match="still recording") as err:
            fetch_file(bus, "default", GOOD[0], "mat")
        assert err.value.code == "busy"
    finally:
        fake.close()
    with pytest.raises(TimeoutError, match="no recorder"):
        list_files(bus, "default", timeout=0.5)
    with pytest.raises(RecordFilesError, match="format"):
        fetch_file(bus, "default", GOOD[0], "xlsx")
