"""The settings a replay runs with: the log's own recorded config, edited by ``--set`` and
``--planner``, validated by the same dataclasses (and messages) as a config file."""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nfdrive.errors import ConfigError
from nfdrive.io.messages import EventRecord
from nfdrive.kinds.planar import PLANNERS

__all__ = [
    "NO_EDITS",
    "Edits",
    "apply_edits",
    "inputs_by_stamp",
    "params_change",
    "parse_set",
    "recorded_table",
]


@dataclass(frozen=True, slots=True)
class Edits:
    """What the user changes: dotted keys with their values, and the planner."""

    sets: tuple[tuple[str, Any], ...] = ()
    planner: str | None = None

    @property
    def any(self) -> bool:
        """Whether anything is changed (else the replay must be exact)."""
        return bool(self.sets) or self.planner is not None

    def describe(self) -> list[str]:
        """One line per change, for the summary."""
        lines = [f"{key}={value!r}" for key, value in self.sets]
        if self.planner is not None:
            lines.append(f"planner={self.planner}")
        return lines


#: No change: the log's own settings.
NO_EDITS = Edits()


def parse_set(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with a dotted key and a TOML value (a bare word is a string)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE with a dotted key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def recorded_table(
    effective: Mapping[str, Any] | None, config_toml: str, source: str
) -> tuple[dict[str, Any], str]:
    """The log's config as tables, and where it came from: the effective config a run records,
    else (logs of older versions) the config text as given."""
    if effective is not None:
        return copy.deepcopy(dict(effective)), f"{source} (recorded effective config)"
    try:
        return tomllib.loads(config_toml), f"{source} (recorded config text)"
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: the recorded config is not valid TOML: {exc}") from None


def apply_edits(
    table: dict[str, Any], edits: Edits, *, sections: Sequence[str], where: str
) -> dict[str, Any]:
    """``table`` with the ``--set`` values put in (only in ``sections``) and the planner
    chosen: ``paper`` drops ``[plus]``, ``plus`` keeps the log's ``[plus]`` or takes its
    defaults."""
    out = copy.deepcopy(table)
    for key, value in edits.sets:
        parts = key.split(".")
        if parts[0] not in sections:
            raise ConfigError(
                f"--set {key}: only {', '.join(sections)} can be changed in a replay "
                "(the rest is what the robot saw)"
            )
        node = out
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {key}: {part} is not a table in {where}")
            node = child
        node[parts[-1]] = value
    if edits.planner is not None:
        if edits.planner not in PLANNERS:
            raise ConfigError(
                f"--planner: expected one of {', '.join(PLANNERS)}, got {edits.planner!r}"
            )
        if edits.planner == "paper":
            out.pop("plus", None)
        else:
            out.setdefault("plus", {})
    return out


#: Events that feed the loop (what the service does to the controller for them, replayed at
#: the stamp of the tick they came before).
INPUT_EVENTS = ("goal", "params", "driver_restarted", "estop", "stop", "reset", "resume")


def inputs_by_stamp(events: tuple[EventRecord, ...]) -> dict[int, list[EventRecord]]:
    """The log's :data:`INPUT_EVENTS` by their stamp."""
    out: dict[int, list[EventRecord]] = {}
    for event in events:
        if event.kind in INPUT_EVENTS:
            out.setdefault(event.stamp_ns, []).append(event)
    return out


def params_change(detail: str) -> dict[str, Any]:
    """The tunables of a ``params`` event (``name=value, ...``, values as Python prints them)."""
    changes: dict[str, Any] = {}
    for item in detail.split(", "):
        name, _, value = item.partition("=")
        changes[name.strip()] = float(value)
    return changes


def base_dir() -> Path:
    """Relative paths in an edited config are taken from the working folder."""
    return Path.cwd()
