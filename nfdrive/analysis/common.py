"""What the analysis of every robot kind shares: loop statistics, the summary's JSON, the stops
and gaps of a log, and the canvas the figures are drawn on.

Figures are matplotlib ``Figure`` objects on the Agg canvas directly: no pyplot, no display and
no change to matplotlib's global backend, so importing the analysis is harmless anywhere.
Times in a summary are seconds since the log's first tick; loop periods milliseconds.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import orjson
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from nfdrive.interfaces import FloatArray
from nfdrive.io.layouts import IntArray, RunLog

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "DPI",
    "LoopStats",
    "RunSummary",
    "loop_stats",
    "new_figure",
    "output_folder",
    "save",
    "stop_indices",
    "summary_fields",
]

DPI = 120


@dataclass(frozen=True, slots=True)
class LoopStats:
    """Measured loop periods (ticks after the first) in milliseconds, and missed deadlines."""

    mean_ms: float
    median_ms: float
    p99_ms: float
    max_ms: float
    overruns: int


@dataclass(frozen=True, slots=True, kw_only=True)
class RunSummary:
    """What ``analyze`` reports about a log of any kind (each kind's summary adds its own).

    ``time_s`` is the time from the first tick to the first ``reached`` tick, None if never
    reached; ``path_length_m`` the length of the path over the whole log (the base's on the
    floor, an arm's flange in space); ``min_clearance_m`` the smallest clearance to an obstacle
    over the ticks (None if none was seen; negative means contact); ``missing_ticks`` counts
    tick numbers absent between the first and the last tick (records a full queue dropped in
    real time).
    """

    log: str
    kind: str
    ticks: int
    duration_s: float
    recovered: bool
    reached: bool
    time_s: float | None
    path_length_m: float
    min_clearance_m: float | None
    collided: bool
    loop: LoopStats | None
    missing_ticks: int

    def to_json(self) -> str:
        """The summary as indented JSON."""
        fields = asdict(cast("DataclassInstance", self))  # every subclass is a dataclass
        return orjson.dumps(fields, option=orjson.OPT_INDENT_2).decode() + "\n"


def _ms(value_ns: float) -> float:
    return float(value_ns) / 1e6


def loop_stats(period_ns: IntArray, overruns: IntArray) -> LoopStats | None:
    """Loop statistics of per-tick periods and overrun counts; None without a measured period."""
    # The first tick has no predecessor: its period is 0 by convention.
    periods = period_ns[period_ns > 0].astype(np.float64)
    if not periods.size:
        return None
    return LoopStats(
        mean_ms=_ms(periods.mean()),
        median_ms=_ms(float(np.median(periods))),
        p99_ms=_ms(float(np.percentile(periods, 99))),
        max_ms=_ms(periods.max()),
        overruns=int(overruns.max()),
    )


def summary_fields(
    data: RunLog[Any],
    kind: str,
    *,
    reached: Sequence[bool],
    collided: bool,
    steps_m: FloatArray,
    clearance_m: FloatArray,
) -> dict[str, Any]:
    """The :class:`RunSummary` fields of a log, from what the kind measures per tick:
    ``reached`` (at the goal), the ``steps_m`` between ticks, the ``clearance_m``."""
    time_s = data.time_s
    reached_at = [index for index, at_goal in enumerate(reached) if at_goal]
    finite = clearance_m[np.isfinite(clearance_m)]
    span = int(data.tick[-1] - data.tick[0] + 1) if data.ticks else 0
    return {
        "log": data.path,
        "kind": kind,
        "ticks": data.ticks,
        "duration_s": float(time_s[-1]) if data.ticks else 0.0,
        "recovered": data.recovered,
        "reached": bool(reached_at),
        "time_s": float(time_s[reached_at[0]]) if reached_at else None,
        "path_length_m": float(steps_m.sum()) if steps_m.size else 0.0,
        "min_clearance_m": float(finite.min()) if finite.size else None,
        "collided": collided,
        "loop": loop_stats(data.period_ns, data.overruns),
        "missing_ticks": max(span - data.ticks, 0),
    }


def stop_indices(modes: Sequence[object], stop_modes: Collection[object]) -> list[int]:
    """The ticks (positions) at which the robot entered one of ``stop_modes``."""
    out: list[int] = []
    previous: object = None
    for index, mode in enumerate(modes):
        if mode in stop_modes and mode != previous:
            out.append(index)
        previous = mode
    return out


def new_figure(width: float, height: float) -> Figure:
    """A figure of ``width`` x ``height`` inches on its own Agg canvas."""
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def save(figure: Figure, path: Path) -> Path:
    """Write ``figure`` as PNG; returns ``path``."""
    figure.savefig(os.fspath(path), format="png")
    return path


def output_folder(out_dir: str | os.PathLike[str]) -> Path:
    """The figures' folder, created if needed."""
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    return folder
