"""Tick-by-tick comparison of what was commanded with what the replay commanded, and the
summary of it (``replay.json``, ``--json``) with its time series (``difference.csv``).

With no edits the replay must be exact: every command, activation, selection and mode equal
bit for bit. A log from another nfdrive version is judged within :data:`VERSION_TOLERANCE`
instead (a change of numerics, such as a faster field step, moves the last bits), its modes
still equal.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nfdrive import __version__
from nfdrive.geometry import wrap_angles
from nfdrive.interfaces import FloatArray
from nfdrive.io.layouts import RunLog
from nfdrive.io.planar.log import LogData
from nfdrive.io.planar.schemas import Mode
from nfdrive.replay.config import Edits
from nfdrive.replay.planar import PlanarSettings, PlanarTrace

__all__ = [
    "OPEN_LOOP",
    "VERSION_TOLERANCE",
    "abs_stats",
    "agree_within",
    "compare_planar",
    "log_section",
    "missing_ticks",
    "mode_changes",
    "tolerance_for",
    "write_difference_csv",
]

#: How far numbers may differ when the log was written by another nfdrive version: m/s, rad/s
#: and field activation alike.
VERSION_TOLERANCE = 1e-6

#: What the summary says about every open-loop replay.
OPEN_LOOP = (
    "open loop: the replayed controller was fed the observations the robot made while it was "
    "driven by the logged commands; what the replay commands cannot change what the robot then "
    "saw, so differences are what it would have commanded at each moment, not where it would "
    "have gone"
)

#: Longest list of mode changes or segments the summary spells out (the CSV has every tick).
MAX_LISTED = 50


@dataclass(frozen=True, slots=True)
class Compared:
    """Per-tick differences of the replayed ticks."""

    linear_mps: FloatArray
    angular_radps: FloatArray
    heading_rad: FloatArray
    activation: FloatArray


def differences(logged: PlanarTrace, replayed: PlanarTrace) -> Compared:
    """Replayed minus logged, per tick (heading: the selected direction, nan where either
    field had collapsed; activation: largest absolute difference over the field)."""
    act = np.abs(replayed.activation - logged.activation)
    act_max = np.where(
        np.all(np.isnan(act), axis=1), 0.0, np.nanmax(np.where(np.isnan(act), -1.0, act), axis=1)
    )
    return Compared(
        linear_mps=replayed.linear_mps - logged.linear_mps,
        angular_radps=replayed.angular_radps - logged.angular_radps,
        heading_rad=wrap_angles(replayed.selected_rad - logged.selected_rad),
        activation=act_max,
    )


def agree_within(a: Any, b: Any, tolerance: float) -> Any:
    if tolerance == 0.0:
        return (a == b) | (np.isnan(a) & np.isnan(b))
    return (np.abs(a - b) <= tolerance) | (np.isnan(a) & np.isnan(b))


def _agree(logged: PlanarTrace, replayed: PlanarTrace, tolerance: float) -> dict[str, Any]:
    """Per field, a boolean per tick: do they agree?"""
    act = agree_within(replayed.activation, logged.activation, tolerance)
    return {
        "command": agree_within(replayed.linear_mps, logged.linear_mps, tolerance)
        & agree_within(replayed.angular_radps, logged.angular_radps, tolerance),
        "controller_command": agree_within(
            replayed.controller_linear_mps, logged.controller_linear_mps, tolerance
        )
        & agree_within(
            replayed.controller_angular_radps, logged.controller_angular_radps, tolerance
        ),
        "activation": np.all(act, axis=1),
        "peak_activation": agree_within(
            replayed.peak_activation, logged.peak_activation, tolerance
        ),
        "selected_index": replayed.selected_index == logged.selected_index,
        "mode": np.asarray([a is b for a, b in zip(replayed.mode, logged.mode, strict=True)]),
    }


def abs_stats(values: FloatArray) -> dict[str, float | None]:
    finite = np.abs(values[np.isfinite(values)])
    if not finite.size:
        return {"max_abs": None, "mean_abs": None, "p95_abs": None}
    return {
        "max_abs": float(finite.max()),
        "mean_abs": float(finite.mean()),
        "p95_abs": float(np.percentile(finite, 95)),
    }


def mode_changes(modes: Sequence[StrEnum], ticks: Any) -> list[list[Any]]:
    out: list[list[Any]] = []
    for k in range(1, len(modes)):
        if modes[k] is not modes[k - 1]:
            out.append([int(ticks[k]), modes[k - 1].value, modes[k].value])
    return out


def _segments(mask: Any, data: LogData, index: Any) -> list[dict[str, Any]]:
    """Runs of consecutive True in ``mask``: first and last tick, time and place of the first."""
    # A run starts where the mask rises and ends where it falls (padded with False both ends).
    edges = np.diff(
        np.concatenate(([False], np.asarray(mask, dtype=bool), [False])).astype(np.int8)
    )
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    out: list[dict[str, Any]] = []
    for first, last in zip(starts.tolist(), stops.tolist(), strict=True):
        i = int(index[first])
        out.append(
            {
                "from_tick": int(data.tick[i]),
                "to_tick": int(data.tick[int(index[last])]),
                "time_s": float(data.time_s[i]),
                "x_m": float(data.x_m[i]),
                "y_m": float(data.y_m[i]),
            }
        )
    return out


def logged_outcome(data: LogData) -> str | None:
    """The outcome the run's events name (None if the log ends before one)."""
    for event in data.events:
        if event.kind.startswith("outcome_"):
            return event.kind.removeprefix("outcome_")
    return None


def replayed_outcome(data: LogData, trace: PlanarTrace, settings: PlanarSettings) -> dict[str, Any]:
    """What the replayed modes say the run's outcome would have been, as far as an open-loop
    replay can tell: reached (the goal tolerance is met on the same poses), stopped (the field
    collapsed and the robot stood for ``stall_timeout_s``; the service decides this on the
    virtual clock only), collision or fault (as logged: the replay cannot avoid them)."""
    stall_ns = settings.service.stall_timeout_s * 1e9
    virtual = data.header.clock.value == "virtual"
    since: int | None = None
    for row, mode in enumerate(trace.mode):
        i = int(trace.index[row])
        now = int(data.stamp_ns[i])
        tick = int(data.tick[i])
        if mode is Mode.REACHED:
            return {"outcome": "reached", "tick": tick}
        if mode is Mode.COLLIDED:
            return {"outcome": "collision", "tick": tick}
        standing = trace.linear_mps[row] == 0.0 and trace.angular_radps[row] == 0.0
        if mode is Mode.COLLAPSED and standing:
            since = now if since is None else since
            if virtual and now - since >= stall_ns:
                return {"outcome": "stopped", "tick": tick}
        else:
            since = None
    return {"outcome": None, "tick": None}


def compare_planar(
    data: LogData,
    logged: PlanarTrace,
    replayed: PlanarTrace,
    settings: PlanarSettings,
    logged_settings: PlanarSettings,
    edits: Edits,
) -> dict[str, Any]:
    """The replay's summary (JSON-ready)."""
    tolerance = tolerance_for(data)
    agree = _agree(logged, replayed, tolerance)
    exact_agree = _agree(logged, replayed, 0.0)
    all_agree: npt.NDArray[np.bool_] = np.ones(len(logged.index), dtype=bool)
    for ok in agree.values():
        all_agree &= ok
    differs = np.flatnonzero(~all_agree)
    diff = differences(logged, replayed)
    time_s = data.time_s
    first: dict[str, Any] | None = None
    if differs.size:
        row = int(differs[0])
        i = int(logged.index[row])
        first = {
            "tick": int(data.tick[i]),
            "time_s": float(time_s[i]),
            "x_m": float(data.x_m[i]),
            "y_m": float(data.y_m[i]),
            "fields": [name for name, ok in agree.items() if not ok[row]],
            "logged": _tick_view(logged, row),
            "replayed": _tick_view(replayed, row),
        }
    collapsed_log = np.asarray([m is Mode.COLLAPSED for m in logged.mode], dtype=bool)
    collapsed_rep = np.asarray([m is Mode.COLLAPSED for m in replayed.mode], dtype=bool)
    modes_differ = ~agree["mode"]
    return {
        **log_section(data, "planar", logged.index, logged_settings.origin, edits),
        "planner": {"logged": logged_settings.planner, "replayed": settings.planner},
        "exact": bool(all(bool(np.all(ok)) for ok in exact_agree.values())),
        "tolerance": tolerance,
        "agrees": bool(differs.size == 0),
        "ticks_differing": int(differs.size),
        "first_divergence": first,
        "difference": {
            "linear_mps": abs_stats(diff.linear_mps),
            "angular_radps": abs_stats(diff.angular_radps),
            "heading_rad": abs_stats(diff.heading_rad),
            "activation": abs_stats(diff.activation),
        },
        "modes": {
            "logged": dict(Counter(m.value for m in logged.mode)),
            "replayed": dict(Counter(m.value for m in replayed.mode)),
            "ticks_differing": int(np.count_nonzero(modes_differ)),
            "changes_logged": mode_changes(logged.mode, data.tick[logged.index])[:MAX_LISTED],
            "changes_replayed": mode_changes(replayed.mode, data.tick[replayed.index])[:MAX_LISTED],
        },
        "collapse": {
            "logged_ticks": int(np.count_nonzero(collapsed_log)),
            "replayed_ticks": int(np.count_nonzero(collapsed_rep)),
            "only_logged": _segments(collapsed_log & ~collapsed_rep, data, logged.index)[
                :MAX_LISTED
            ],
            "only_replayed": _segments(collapsed_rep & ~collapsed_log, data, logged.index)[
                :MAX_LISTED
            ],
        },
        "outcome": {
            "logged": logged_outcome(data),
            "replayed": replayed_outcome(data, replayed, settings),
        },
        "replay_faults": {str(int(data.tick[i])): text for i, text in replayed.faults.items()},
    }


def missing_ticks(ticks: Any) -> list[list[int]]:
    """``[after_tick, count]`` per gap in the tick numbers."""
    steps = np.diff(ticks)
    return [[int(ticks[k]), int(steps[k] - 1)] for k in np.flatnonzero(steps > 1)][:MAX_LISTED]


def tolerance_for(data: RunLog[Any]) -> float:
    """0 (bit-exact) for a log of this version, :data:`VERSION_TOLERANCE` for another's."""
    return 0.0 if data.header.nfdrive_version == __version__ else VERSION_TOLERANCE


def log_section(
    data: RunLog[Any], kind: str, index: Any, origin: str, edits: Edits
) -> dict[str, Any]:
    """What every replay summary says about the log, the version and the changes."""
    header = data.header
    time_s = data.time_s
    version = header.nfdrive_version
    return {
        "log": {
            "path": data.path,
            "kind": kind,
            "nfdrive_version": version,
            "replayed_by": __version__,
            "clock": header.clock.value,
            "rate_hz": header.rate_hz,
            "ticks": len(index),
            "duration_s": float(time_s[-1]) if data.ticks else 0.0,
            "recovered": data.recovered,
            "settings_from": origin,
            # Ticks the recorder dropped (real time, queue full): past a gap the controller
            # missed an observation the robot's controller had, so exactness ends there.
            "missing_ticks": missing_ticks(data.tick[index]),
        },
        "open_loop": OPEN_LOOP,
        "changes": edits.describe(),
        "version_note": None
        if version == __version__
        else (
            f"written by nfdrive {version}, replayed by {__version__}: numbers compared "
            f"within {VERSION_TOLERANCE:g}, modes exactly"
        ),
    }


def _tick_view(trace: PlanarTrace, row: int) -> dict[str, Any]:
    selected = float(trace.selected_rad[row])
    return {
        "linear_mps": float(trace.linear_mps[row]),
        "angular_radps": float(trace.angular_radps[row]),
        "selected_rad": None if math.isnan(selected) else selected,
        "peak_activation": float(trace.peak_activation[row]),
        "mode": trace.mode[row].value,
    }


def write_difference_csv(
    data: LogData, logged: PlanarTrace, replayed: PlanarTrace, path: Path
) -> Path:
    """Every replayed tick: time, place, both commands, both headings, both modes."""
    columns = (
        "tick",
        "time_s",
        "x_m",
        "y_m",
        "logged_linear_mps",
        "replayed_linear_mps",
        "logged_angular_radps",
        "replayed_angular_radps",
        "logged_heading_rad",
        "replayed_heading_rad",
        "logged_peak",
        "replayed_peak",
        "logged_mode",
        "replayed_mode",
    )
    time_s = data.time_s
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for row, i in enumerate(logged.index):
            writer.writerow(
                (
                    int(data.tick[i]),
                    repr(float(time_s[i])),
                    repr(float(data.x_m[i])),
                    repr(float(data.y_m[i])),
                    repr(float(logged.linear_mps[row])),
                    repr(float(replayed.linear_mps[row])),
                    repr(float(logged.angular_radps[row])),
                    repr(float(replayed.angular_radps[row])),
                    repr(float(logged.selected_rad[row])),
                    repr(float(replayed.selected_rad[row])),
                    repr(float(logged.peak_activation[row])),
                    repr(float(replayed.peak_activation[row])),
                    logged.mode[row].value,
                    replayed.mode[row].value,
                )
            )
    return path
