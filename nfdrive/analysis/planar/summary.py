"""The numbers of a mobile base's run: did it reach the goal, how long, how far, how close to
obstacles (times and periods as :mod:`nfdrive.analysis.common` says)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nfdrive.analysis.common import RunSummary, stop_indices, summary_fields
from nfdrive.io.planar.log import LogData
from nfdrive.io.planar.schemas import Mode

__all__ = ["StopEvent", "Summary", "summarize"]

#: Modes in which the robot stands still of its own accord (a stop of the paper's Fig. 5).
STOP_MODES = frozenset({Mode.COLLAPSED, Mode.STOPPED})


@dataclass(frozen=True, slots=True)
class StopEvent:
    """The robot entered a stop mode (field collapsed, or stopped) at this tick."""

    tick: int
    time_s: float
    mode: Mode


@dataclass(frozen=True, slots=True, kw_only=True)
class Summary(RunSummary):
    """What ``analyze`` reports about a mobile base's log: :class:`RunSummary`, whose
    ``min_clearance_m`` here is the gap between the robot's disk and the nearest obstacle the
    sensor saw (the smallest scan range minus the robot radius), and the stops."""

    stops: tuple[StopEvent, ...]


def _stops(data: LogData) -> tuple[StopEvent, ...]:
    time_s = data.time_s
    return tuple(
        StopEvent(int(data.tick[i]), float(time_s[i]), data.mode[i])
        for i in stop_indices(data.mode, STOP_MODES)
    )


def summarize(data: LogData) -> Summary:
    """The summary of a log already read."""
    return Summary(
        **summary_fields(
            data,
            "planar",
            reached=[mode is Mode.REACHED for mode in data.mode],
            collided=any(mode is Mode.COLLIDED for mode in data.mode),
            steps_m=np.hypot(np.diff(data.x_m), np.diff(data.y_m)),
            clearance_m=data.min_range_m - data.header.robot_radius_m,
        ),
        stops=_stops(data),
    )
