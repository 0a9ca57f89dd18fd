"""The shipped layout against a fresh recording: every panel's topic is a channel of the file, every
message path a field of that channel's schema as the file carries it (its index within the array)."""

from __future__ import annotations

import json
import re

from mcap.reader import make_reader

from backend.foxglove.layout import layout_json
from tests.foxglove.test_layout import PATH, ROOT, panels

FIELD = re.compile(r"^(?P<type>\w+)(?:\[(?P<n>\d+)\])?\s+(?P<name>\w+)")


def _fields(schema_text: str) -> dict[str, int | None]:
    """name -> array length (None: a scalar) of a ros2msg schema's fields."""
    out: dict[str, int | None] = {}
    for line in schema_text.splitlines():
        m = FIELD.match(line.strip())
        if m and not line.strip().startswith("#"):
            out[m["name"]] = int(m["n"]) if m["n"] else None
    return out


def test_every_panels_topic_and_path_resolves_in_a_fresh_recording(recorded):
    path, _ = recorded
    lay = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert lay == json.loads(layout_json("default"))
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    checked = 0
    for kind, config in panels(lay):
        for series in config.get("paths", []):
            m = PATH.match(series["value"])
            assert m and counts.get(m["topic"], 0) > 0, series["value"]
            schema = schemas[m["topic"]]
            assert schema.encoding == "ros2msg", schema.encoding
            fields = _fields(schema.data.decode())
            assert m["field"] in fields, series["value"]
            if m["i"] is not None:
                assert fields[m["field"]] is not None and int(m["i"]) < fields[m["field"]], series["value"]
            checked += 1
        for topic in config.get("topics", {}):
            assert counts.get(topic, 0) > 0 and schemas[topic].name == "foxglove.SceneUpdate", topic
            checked += 1
    assert checked == 15                # 14 series and the scene
