"""Typed parsing of TOML tables into frozen dataclasses, strict about every key.

The dataclass is the schema: its fields' types say what each key must hold, its defaults which
keys may be left out, and its ``__post_init__`` checks ranges by raising ``ValueError`` with a
message of the form ``"<field>: expected <what>, got <value>"``. Every error becomes one
:class:`ConfigError` naming the file, the dotted key and what was expected.

Supported field types: ``bool``, ``int``, ``float`` (finite; an integer is accepted), ``str``,
``Path`` (relative paths resolved against the config file's folder), ``enum.Enum`` (by value),
nested dataclasses (TOML tables), ``X | None``, ``tuple[X, ...]`` (an array; of dataclasses,
an array of tables) and ``tuple[X, Y]`` (an array of exactly that many). Items of an array are
named by their index: ``circle[2].radius_m``.

:func:`read_toml` reads a file's tables, failing with the file's name: every TOML file nfdrive
reads (configs, a router's settings, arenas) comes in through it.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from nfdrive.errors import ConfigError

T = TypeVar("T")


@dataclasses.dataclass(frozen=True, slots=True)
class Where:
    """Where a value came from: the file, its folder for relative paths, the dotted key."""

    file: str
    base_dir: Path
    key: str = ""

    def child(self, name: str) -> Where:
        """The location of a key inside this table, or of an item (``name`` ``"[i]"``)."""
        dot = "." if self.key and not name.startswith("[") else ""
        return Where(self.file, self.base_dir, f"{self.key}{dot}{name}")

    def error(self, expected: str, got: object) -> ConfigError:
        """An error naming file, key, expectation and the value found."""
        shown = f"{type(got).__name__} {got!r}" if not isinstance(got, Mapping) else "a table"
        return ConfigError(f"{self.file}: {self.key or '<top>'}: expected {expected}, got {shown}")


def read_text(path: Path, name: str) -> str:
    """The text of a file; ConfigError naming it (``name``) if it cannot be read."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{name}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{name}: cannot read: {exc}") from None


def parse_toml(text: str, name: str) -> dict[str, Any]:
    """The tables of TOML text; ConfigError naming the file if it is not valid TOML."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML: {exc}") from None


def read_toml(path: Path, name: str | None = None) -> dict[str, Any]:
    """The tables of a TOML file, ``name`` (default: the path) in every message."""
    name = str(path) if name is None else name
    return parse_toml(read_text(path, name), name)


def parse_dataclass(cls: type[T], table: object, where: Where, base: T | None = None) -> T:
    """Build ``cls`` from a TOML table, refusing unknown keys, missing keys and bad values.

    Keys left out take the field's default, or the value in ``base`` when given (a nested
    table overrides only the keys it names).
    """
    if not isinstance(table, Mapping):
        raise where.error(f"a table of {cls.__name__}", table)
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(
            f"{where.file}: {where.child(unknown[0]).key}: unknown key (expected one of: {known})"
        )
    values: dict[str, Any] = {}
    for name, f in fields.items():
        nested_base = f.default if dataclasses.is_dataclass(f.default) else None
        if base is not None:
            nested_base = getattr(base, name)
        if name in table:
            hint = hints[name]
            if dataclasses.is_dataclass(nested_base) and isinstance(hint, type):
                values[name] = parse_dataclass(hint, table[name], where.child(name), nested_base)
            else:
                values[name] = parse_value(hint, table[name], where.child(name))
        elif base is not None:
            values[name] = getattr(base, name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{where.file}: {where.child(name).key}: missing key")
    try:
        return cls(**values)
    except ValueError as exc:
        # __post_init__ says "<field>: expected ..., got ...": prefix the table's key.
        message = str(exc)
        prefix = f"{where.key}." if where.key else ""
        raise ConfigError(f"{where.file}: {prefix}{message}") from None


def parse_value(hint: Any, value: object, where: Where) -> Any:
    """Check and convert one TOML value against a type hint."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(options) != 1:
            raise TypeError(f"unsupported union {hint!r}")
        return parse_value(options[0], value, where)
    if origin is tuple:
        args = typing.get_args(hint)
        if Ellipsis in args:
            if len(args) != 2 or args[0] is Ellipsis:
                raise TypeError(f"unsupported tuple {hint!r}")
            if not isinstance(value, list):
                raise where.error("an array", value)
            items = [args[0]] * len(value)
        else:
            if not isinstance(value, list) or len(value) != len(args):
                kind = "numbers" if all(a is float for a in args) else "values"
                raise where.error(f"an array of {len(args)} {kind}", value)
            items = list(args)
        return tuple(
            parse_value(item, v, where.child(f"[{i}]"))
            for i, (item, v) in enumerate(zip(items, value, strict=True))
        )
    if hint is bool:
        if not isinstance(value, bool):
            raise where.error("true or false", value)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise where.error("an integer", value)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise where.error("a number", value)
        if not math.isfinite(value):
            raise where.error("a finite number", value)
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise where.error("a string", value)
        return value
    if hint is Path:
        if not isinstance(value, str) or not value:
            raise where.error("a path (string)", value)
        path = Path(value).expanduser()
        return path if path.is_absolute() else where.base_dir / path
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        allowed = [m.value for m in hint]
        for member in hint:
            if member.value == value:
                return member
        raise where.error(f"one of {allowed}", value)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return parse_dataclass(hint, value, where)
    raise TypeError(f"unsupported config type {hint!r} at {where.key}")


# -- the other way: a parsed dataclass back to a table, TOML text, and a JSON Schema ---------
def unparse_dataclass(value: object) -> dict[str, Any]:
    """The table that :func:`parse_dataclass` reads back into ``value``: every init field,
    defaults included; ``None`` is left out (TOML has no null, and a left-out key takes its
    default), paths as strings, enums by value."""
    if not dataclasses.is_dataclass(value) or isinstance(value, type):
        raise TypeError(f"{value!r} is not a dataclass instance")
    table: dict[str, Any] = {}
    for f in dataclasses.fields(value):
        if f.init:
            item = _unparse(getattr(value, f.name))
            if item is not None:
                table[f.name] = item
    return table


def _unparse(value: object) -> Any:
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple):
        return [_unparse(v) for v in value]
    return unparse_dataclass(value)


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def dump_toml(table: Mapping[str, Any], header: str = "") -> str:
    """TOML text of a table of tables, scalars, arrays and tables in arrays (inline), as
    :func:`unparse_dataclass` makes them; ``header`` becomes a comment at the top."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    _dump_table(table, [], lines)
    return "\n".join(lines).strip("\n") + "\n"


def _dump_table(
    table: Mapping[str, Any], path: list[str], lines: list[str], *, element: bool = False
) -> None:
    """``[a.b]`` (or ``[[a.b]]``, an ``element`` of an array of tables), its keys, then its
    tables and arrays of tables."""
    tables = [(k, v) for k, v in table.items() if isinstance(v, Mapping)]
    arrays = [(k, v) for k, v in table.items() if _table_array(v)]
    scalars = [
        (k, v) for k, v in table.items() if not isinstance(v, Mapping) and not _table_array(v)
    ]
    name = ".".join(_toml_key(p) for p in path)
    if element:
        lines += ["", f"[[{name}]]"]
    elif path and (scalars or not (tables or arrays)):
        lines += ["", f"[{name}]"]
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in scalars]
    for key, sub in tables:
        _dump_table(sub, [*path, key], lines)
    for key, items in arrays:
        for item in items:
            _dump_table(item, [*path, key], lines, element=True)


def _table_array(value: object) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key, ensure_ascii=False)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # the shortest text that reads back to the same float
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON's escapes are TOML's
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + items + " }" if items else "{}"
    raise TypeError(f"no TOML for {value!r}")


def json_schema(cls: type, *, title: str | None = None) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12 keywords) of the table :func:`parse_dataclass` accepts for
    ``cls``, derived from its fields: types, enums, which keys may be left out (and their
    defaults), no unknown keys. Ranges checked in ``__post_init__`` are not in it: ``nfdrive
    check`` is the authority; the schema is for editors and generators."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    properties: dict[str, Any] = {}
    required = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        prop = _json_type(hints[f.name])
        if f.default is not dataclasses.MISSING:
            default = _unparse(f.default)
            if default is not None and not (
                isinstance(default, float) and not math.isfinite(default)
            ):
                prop["default"] = default
        elif f.default_factory is dataclasses.MISSING:
            required.append(f.name)
        properties[f.name] = prop
    schema: dict[str, Any] = {
        "type": "object",
        "title": title or cls.__name__,
        "properties": properties,
        "additionalProperties": False,
    }
    doc = (cls.__doc__ or "").strip().split("\n\n")[0]
    if doc:
        schema["description"] = " ".join(doc.split())
    if required:
        schema["required"] = required
    return schema


def _json_type(hint: Any) -> dict[str, Any]:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        (option,) = [a for a in typing.get_args(hint) if a is not type(None)]
        return _json_type(option)  # None is a left-out key: TOML has no null
    if origin is tuple:
        args = typing.get_args(hint)
        if Ellipsis in args:
            return {"type": "array", "items": _json_type(args[0])}
        return {
            "type": "array",
            "prefixItems": [_json_type(a) for a in args],
            "minItems": len(args),
            "maxItems": len(args),
        }
    simple = {bool: "boolean", int: "integer", float: "number", str: "string", Path: "string"}
    if hint in simple:
        return {"type": simple[hint]}
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return {"enum": [m.value for m in hint]}
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return json_schema(hint)
    raise TypeError(f"unsupported config type {hint!r}")
