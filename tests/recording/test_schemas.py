"""Every JSON Schema a recording carries is one Foxglove's JSON Schema parser keeps."""

from __future__ import annotations

import pytest

from backend.bus.schemas import JSON_SCHEMAS, dataclass_schema
from backend.control.config import LabConfig

TYPES = {"object", "array", "string", "number", "integer", "boolean"}


def untyped(schema: dict, path: str = "") -> list[str]:
    """Paths of properties without a supported type, objects without properties, arrays without items."""
    t = schema.get("type")
    if t not in TYPES:
        return [path or "(root)"]
    if t == "object":
        if not isinstance(schema.get("properties"), dict):
            return [f"{path} (no properties)"]
        return [p for k, v in schema["properties"].items() for p in untyped(v, f"{path}.{k}")]
    if t == "array":
        return untyped(schema.get("items", {}), f"{path}[]") if isinstance(schema.get("items"), dict) else [path]
    return []


@pytest.mark.parametrize("name", sorted(JSON_SCHEMAS))
def test_every_property_is_typed(name):
    assert untyped(JSON_SCHEMAS[name]) == []


def test_the_walk_finds_what_studio_refuses():
    assert untyped({"type": "object", "properties": {"patch": {}}}) == [".patch"]
    assert untyped({"type": "object", "properties": {"config": {"type": "object"}}}) == [".config (no properties)"]


def test_the_configuration_schema_follows_the_dataclasses():
    full, patch = dataclass_schema(LabConfig), dataclass_schema(LabConfig, required=False)
    assert set(full["properties"]) == set(LabConfig().to_dict()) and set(full["required"]) == set(full["properties"])
    assert patch["required"] == [] and patch["additionalProperties"] is False
    assert full["properties"]["lqr"]["properties"]["q"] == {"type": "array", "items": {"type": "number"}}
    assert full["properties"]["observer"]["properties"]["custom_outputs"]["items"] == {"type": "string"}
