"""``helilab recording repair`` says what the end of a killed file holds: a clean record boundary, or a
partial record and where it starts."""

from __future__ import annotations

import argparse

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from backend.cli.rec import cmd_repair
from backend.recording.reader import ScanReport, scan


@pytest.fixture
def finalised(tmp_path):
    """A finalised file of several chunks (one message each), and the offsets its chunks start at."""
    path = tmp_path / "full.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=64, compression=CompressionType.NONE)
        w.start(profile="", library="test")
        cid = w.register_channel("helilab/default/status", "json", w.register_schema("S", "jsonschema", b"{}"))
        for i in range(8):
            w.add_message(cid, log_time=i * 10**9, data=b'{"n": %d, "pad": "%s"}' % (i, b"x" * 80),
                          publish_time=i * 10**9)
        w.finish()
    with open(path, "rb") as fh:
        starts = [c.chunk_start_offset for c in make_reader(fh).get_summary().chunk_indexes]
    return path, sorted(starts)


def _repair(src, tmp_path, capsys) -> tuple[str, int]:
    out = tmp_path / "fixed.mcap"
    assert cmd_repair(argparse.Namespace(file=src, out=out)) == 0
    return capsys.readouterr().out, sum(1 for _ in scan(out))


def test_a_file_killed_on_a_record_boundary_is_a_clean_end(finalised, tmp_path, capsys):
    path, starts = finalised
    cut = tmp_path / "boundary.mcap"
    cut.write_bytes(path.read_bytes()[:starts[4]])           # the fourth chunk and its indexes end here
    report = ScanReport()
    assert sum(1 for _ in scan(cut, report)) == 4
    assert report.clean_end == starts[4] and report.truncated_at is None
    said, kept = _repair(cut, tmp_path, capsys)
    assert kept == 4
    assert f"ends on a record boundary at byte {starts[4]}" in said and "mid-record" not in said, said


def test_a_file_killed_inside_a_record_names_the_partial_record(finalised, tmp_path, capsys):
    path, starts = finalised
    cut = tmp_path / "partial.mcap"
    cut.write_bytes(path.read_bytes()[:starts[4] + 30])       # 30 bytes into the fifth chunk
    report = ScanReport()
    assert sum(1 for _ in scan(cut, report)) == 4
    assert (report.truncated_at, report.partial_bytes, report.clean_end) == (starts[4], 30, None)
    said, kept = _repair(cut, tmp_path, capsys)
    assert kept == 4
    assert f"a partial record of 30 bytes at byte {starts[4]}" in said and "record boundary" not in said, said


def test_a_finalised_file_has_nothing_to_say(finalised, tmp_path, capsys):
    path, _ = finalised
    said, kept = _repair(path, tmp_path, capsys)
    assert kept == 8 and said.count("\n") == 1 and "not finalised" not in said
