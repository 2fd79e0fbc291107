"""``configs/default.toml`` is the reference of every key: each table in it names every field of
its dataclass (set, or in a comment where the key has no value to show: an optional path, a
user, ...), and each value set is the dataclass's default unless its comment says ``not
default`` (and why)."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from nfdrive.control import PlanarParams
from nfdrive.control.recovery import RecoveryParams
from nfdrive.control.scan_filter import ScanFilterParams
from nfdrive.field import FieldParams, KernelParams
from nfdrive.interfaces import RobotSpec
from nfdrive.io.zenoh_link import ZenohSettings
from nfdrive.runtime.config import LogConfig, ServiceConfig
from nfdrive.sim.driver import SimConfig
from nfdrive.sim.realism import (
    ActuationErrors,
    OdometryErrors,
    RealismConfig,
    ScanFaults,
    Sectors,
)

DEFAULT = Path(__file__).resolve().parents[1] / "configs" / "default.toml"

#: Each table of the file and the dataclass it is parsed into.
TABLES: dict[str, type[Any]] = {
    "service": ServiceConfig,
    "robot": RobotSpec,
    "controller": PlanarParams,
    "controller.field": FieldParams,
    "controller.field.kernel": KernelParams,
    "driver.sim": SimConfig,
    "driver.sim.realism": RealismConfig,
    "driver.sim.realism.scan": ScanFaults,
    "driver.sim.realism.sectors": Sectors,
    "driver.sim.realism.odometry": OdometryErrors,
    "driver.sim.realism.actuation": ActuationErrors,
    "log": LogConfig,
    "zenoh": ZenohSettings,
}

_HEADER = re.compile(r"^#?\s*\[([a-z_.]+)\]")
_KEY = re.compile(r"^(#\s*)?([a-z_0-9]+)\s*=\s*[^#]*(#.*)?$")


def _lines_by_table(text: str) -> dict[str, list[re.Match[str]]]:
    """The key lines of each table (commented ones too), by dotted table name."""
    tables: dict[str, list[re.Match[str]]] = {}
    current = ""
    for line in text.splitlines():
        header = _HEADER.match(line)
        if header is not None:
            current = header.group(1)
            continue
        key = _KEY.match(line)
        if key is not None and current:
            tables.setdefault(current, []).append(key)
    return tables


def _table(data: dict[str, Any], dotted: str) -> dict[str, Any]:
    for part in dotted.split("."):
        data = data[part]
    return data


def _toml_value(value: Any) -> Any:
    """A default as TOML reads it (a tuple as a list, an enum as its value, a path as text)."""
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    return getattr(value, "value", value)


@pytest.mark.parametrize("name", list(TABLES))
def test_each_table_of_the_default_config_names_every_field_with_its_default(name: str) -> None:
    text = DEFAULT.read_text()
    values = _table(tomllib.loads(text), name)
    lines = {m.group(2): m for m in _lines_by_table(text).get(name, [])}
    cls = TABLES[name]
    nested = {f"{name}.{key}" for key in values if isinstance(values[key], dict)}
    for field in dataclasses.fields(cls):
        key = field.name
        if f"{name}.{key}" in TABLES:
            assert f"{name}.{key}" in nested or key in lines, f"[{name}.{key}] missing"
            continue
        assert key in lines, f"{DEFAULT.name}: {name}.{key}: not in the file"
        if key not in values:  # commented out: nothing to compare
            continue
        comment = lines[key].group(3) or ""
        if field.default is dataclasses.MISSING or "not default" in comment:
            continue
        assert values[key] == _toml_value(field.default), f"{name}.{key}"
    unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
    assert not unknown, f"{name}: keys the dataclass does not have: {unknown}"


#: Tables that are off unless present (a present table turns its wrapper on): the file shows
#: them commented out, header and keys, each key with its default.
OFF_TABLES: dict[str, type[Any]] = {
    "scan_filter": ScanFilterParams,
    "recovery": RecoveryParams,
}


@pytest.mark.parametrize("name", list(OFF_TABLES))
def test_each_table_that_is_off_by_default_is_shown_commented_with_every_default(
    name: str,
) -> None:
    text = DEFAULT.read_text()
    assert name not in tomllib.loads(text), f"[{name}] must stay off by default"
    lines = {m.group(2): m for m in _lines_by_table(text).get(name, [])}
    assert lines, f"{DEFAULT.name}: [{name}]: not in the file"
    # The commented key lines read as TOML once the "# " is taken off.
    values = tomllib.loads("\n".join(m.group(0).lstrip("# ") for m in lines.values()))
    cls = OFF_TABLES[name]
    for field in dataclasses.fields(cls):
        assert field.name in values, f"{DEFAULT.name}: {name}.{field.name}: not in the file"
        assert values[field.name] == field.default, f"{name}.{field.name}"
    unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
    assert not unknown, f"{name}: keys the dataclass does not have: {unknown}"
