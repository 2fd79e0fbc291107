"""The log a replay reads: one file, a file cut short by SIGKILL, or a log split into pieces.

Everything goes through the one reader (:func:`nfdrive.io.mcap_read.read_log`), so an encoding
change stays behind it. A damaged file is first copied by :func:`~nfdrive.io.mcap_read.
recover_log` (the path of ``nfdrive log recover``) and the copy is read. Pieces of a split log
(a folder of ``*.mcap`` or several files) are read one by one, put in time order by their first
tick and joined into one log; they must come from one run (same robot, config and clock) and
their ticks must follow each other.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nfdrive.errors import LogError
from nfdrive.io.layouts import RunLog
from nfdrive.io.mcap_read import read_log, recover_log

__all__ = ["LogSource", "read_source"]


@dataclass(frozen=True, slots=True)
class LogSource:
    """A log read for replay, and how it was read."""

    data: RunLog[Any]
    #: The files, in time order.
    paths: tuple[str, ...]
    #: Copies made by the recovery of damaged pieces (source -> copy).
    recovered: tuple[tuple[str, str], ...]


def _files(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    files: list[Path] = []
    for item in paths:
        path = Path(item)
        if path.is_dir():
            found = sorted(path.glob("*.mcap"))
            if not found:
                raise LogError(f"{str(path)!r}: a folder without any *.mcap file")
            files += found
        else:
            files.append(path)
    if not files:
        raise LogError("no log given")
    return files


def read_source(paths: Sequence[str | os.PathLike[str]], work_dir: Path | None = None) -> LogSource:
    """Read one log, or the pieces of a split one, for replay; damaged pieces are recovered into
    ``work_dir`` (default: next to the piece) first."""
    pieces: list[RunLog[Any]] = []
    copies: list[tuple[str, str]] = []
    for path in _files(paths):
        data: RunLog[Any] = read_log(path)
        if data.recovered:
            folder = work_dir if work_dir is not None else path.parent
            folder.mkdir(parents=True, exist_ok=True)
            copy = folder / f"{path.stem}.recovered.mcap"
            recover_log(path, copy)
            data = read_log(copy, type(data))
            data = dataclasses.replace(data, path=str(path), recovered=True)
            copies.append((str(path), str(copy)))
        pieces.append(data)
    pieces.sort(key=lambda piece: int(piece.stamp_ns[0]) if piece.ticks else 0)
    joined = pieces[0] if len(pieces) == 1 else _join(pieces)
    return LogSource(joined, tuple(piece.path for piece in pieces), tuple(copies))


def _same_run(first: RunLog[Any], other: RunLog[Any]) -> None:
    a, b = first.header, other.header
    for name in ("robot_id", "clock", "config_toml", "rate_hz"):
        if getattr(a, name) != getattr(b, name):
            raise LogError(
                f"{other.path!r} is not a piece of the run of {first.path!r}: {name} differs"
            )


def _join(pieces: list[RunLog[Any]]) -> RunLog[Any]:
    """One log of the pieces' ticks, in order; a tick both hold (a piece that starts with the
    last tick of the previous one) is kept once."""
    first = pieces[0]
    for piece in pieces[1:]:
        _same_run(first, piece)
    keep: list[np.ndarray[Any, Any]] = []
    last_tick = -1
    for piece in pieces:
        mask = piece.tick > last_tick
        keep.append(mask)
        if piece.ticks:
            last_tick = max(last_tick, int(piece.tick[-1]))
    for piece, mask in zip(pieces, keep, strict=True):
        if not mask.any() and piece.ticks:
            raise LogError(f"{piece.path!r} holds no tick after those of the pieces before it")
    joined: RunLog[Any] = _concat(pieces, keep)
    return joined


def _concat(items: list[Any], keep: list[np.ndarray[Any, Any]]) -> Any:
    first = items[0]
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(first):
        values = [getattr(item, f.name) for item in items]
        head = values[0]
        if f.name == "path":
            changes[f.name] = "+".join(values)
        elif f.name == "header":
            changes[f.name] = head
        elif f.name == "recovered":
            changes[f.name] = any(values)
        elif f.name == "events":
            # Once each (a piece may repeat the end of the one before), in time order; events
            # of one stamp keep the order they were written in.
            seen = {(e.stamp_ns, e.kind, e.detail): e for v in values for e in v}
            changes[f.name] = tuple(sorted(seen.values(), key=lambda e: e.stamp_ns))
        elif isinstance(head, np.ndarray):
            changes[f.name] = np.concatenate(
                [v[m] for v, m in zip(values, keep, strict=True)], axis=0
            )
        elif isinstance(head, tuple):
            changes[f.name] = tuple(
                x for v, m in zip(values, keep, strict=True) for x, k in zip(v, m, strict=True) if k
            )
        elif dataclasses.is_dataclass(head):
            changes[f.name] = None if any(v is None for v in values) else _concat(values, keep)
        elif head is None:
            changes[f.name] = None
        else:
            changes[f.name] = head
    return dataclasses.replace(first, **changes)
