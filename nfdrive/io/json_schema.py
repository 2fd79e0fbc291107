"""Building blocks of the hand-written JSON Schemas (Foxglove's, :mod:`nfdrive.io.foxglove`, and
each kind's own), used as ``from nfdrive.io import json_schema as js``."""

from __future__ import annotations

from typing import Any

JsonSchema = dict[str, Any]


def number(description: str) -> JsonSchema:
    """A number."""
    return {"type": "number", "description": description}


def integer(description: str, minimum: int | None = None) -> JsonSchema:
    """An integer, optionally bounded below."""
    out: JsonSchema = {"type": "integer", "description": description}
    if minimum is not None:
        out["minimum"] = minimum
    return out


def string(description: str) -> JsonSchema:
    """A string."""
    return {"type": "string", "description": description}


def boolean(description: str) -> JsonSchema:
    """true or false."""
    return {"type": "boolean", "description": description}


def array(items: JsonSchema, description: str) -> JsonSchema:
    """An array of ``items``."""
    return {"type": "array", "items": items, "description": description}


def obj(title: str | None, description: str, properties: dict[str, JsonSchema]) -> JsonSchema:
    """An object whose every property is required."""
    out: JsonSchema = {"type": "object", "description": description}
    if title is not None:
        out["title"] = title
    out["properties"] = properties
    out["required"] = list(properties)
    return out


def titled(schema: JsonSchema, title: str) -> JsonSchema:
    """``schema`` as the root of a message schema named ``title``."""
    return {"title": title, **schema}


def enum_of(values: Any, description: str | None = None) -> JsonSchema:
    """A string from ``values`` (a StrEnum)."""
    out: JsonSchema = {"type": "string", "enum": [value.value for value in values]}
    if description is not None:
        out["description"] = description
    return out


#: The loop clock's stamp, as every nfdrive message carries it.
STAMP_NS = integer("Loop clock in ns: virtual from 0 in simulation, Unix ns in real time")


def time_schema(description: str) -> JsonSchema:
    """A ``{"sec", "nsec"}`` time (the shape of Foxglove's ``time``), non-negative."""
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "required": ["sec", "nsec"],
    }
