"""The loop's health as every tick of every robot kind carries it: the measured period, the time
the tick took, the deadlines missed so far, the service's lifecycle and its fault.

Defined once here: the fields (:class:`LoopHealth`, the base of each kind's tick record), their
JSON Schema (:data:`HEALTH_PROPERTIES`, part of each kind's state schema), their message part
(:func:`health_message`) and how they read back, one tick (:func:`decode_health`) or a whole log
(:func:`health_columns`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfdrive.io import json_schema as js
from nfdrive.io.json_schema import JsonSchema
from nfdrive.io.messages import Lifecycle, Message

__all__ = [
    "HEALTH_PROPERTIES",
    "LoopHealth",
    "decode_health",
    "health_columns",
    "health_message",
]


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class LoopHealth:
    """How the loop was doing at a tick.

    ``period_ns`` is the measured time since the previous tick (0 on the first), ``compute_ns``
    the time spent in read-update-write, ``overruns`` the deadlines missed so far; ``fault``
    says why the service is in fault (or that the e-stop is latched).
    """

    period_ns: int
    compute_ns: int
    overruns: int
    lifecycle: Lifecycle = Lifecycle.ACTIVE
    fault: str | None = None


#: The health part of a kind's state schema, in message order.
HEALTH_PROPERTIES: dict[str, JsonSchema] = {
    "period_ns": js.integer("Measured loop period"),
    "compute_ns": js.integer("Time spent in read-update-write"),
    "overruns": js.integer("Deadlines missed so far", 0),
    "lifecycle": js.enum_of(Lifecycle, "Lifecycle state of the service"),
    "fault": {
        "type": ["string", "null"],
        "description": "Why the service is in fault (or the e-stop latched), else null",
    },
}


def health_message(health: LoopHealth) -> Message:
    """The health part of a kind's state message."""
    return {
        "period_ns": health.period_ns,
        "compute_ns": health.compute_ns,
        "overruns": health.overruns,
        "lifecycle": health.lifecycle.value,
        "fault": health.fault,
    }


def decode_health(state: Mapping[str, Any]) -> dict[str, Any]:
    """The health fields of a state message, as keyword arguments of a tick record. Raises
    KeyError, TypeError or ValueError (the caller names the message)."""
    return {
        "period_ns": int(state["period_ns"]),
        "compute_ns": int(state["compute_ns"]),
        "overruns": int(state["overruns"]),
        "lifecycle": Lifecycle(state.get("lifecycle", Lifecycle.ACTIVE.value)),
        "fault": state.get("fault"),
    }


def health_columns(ticks: Iterable[LoopHealth | Mapping[str, Any]]) -> dict[str, Any]:
    """The health of many ticks (records, or keyword dicts of :func:`decode_health`) as the
    columns of a log: integer arrays and tuples, keyword arguments of a log's data."""
    rows = [tick if isinstance(tick, Mapping) else _fields(tick) for tick in ticks]
    return {
        "period_ns": np.asarray([r["period_ns"] for r in rows], dtype=np.int64),
        "compute_ns": np.asarray([r["compute_ns"] for r in rows], dtype=np.int64),
        "overruns": np.asarray([r["overruns"] for r in rows], dtype=np.int64),
        "lifecycle": tuple(r["lifecycle"] for r in rows),
        "fault": tuple(r["fault"] for r in rows),
    }


def _fields(health: LoopHealth) -> dict[str, Any]:
    return {
        "period_ns": health.period_ns,
        "compute_ns": health.compute_ns,
        "overruns": health.overruns,
        "lifecycle": health.lifecycle,
        "fault": health.fault,
    }
