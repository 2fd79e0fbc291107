"""The numbers of an arm run: did the flange reach the goal, how long, how far, how close to the
obstacles, where and why it stopped.

Times and periods as :mod:`nfdrive.analysis.common` says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nfdrive.analysis.common import RunSummary, stop_indices, summary_fields
from nfdrive.io.arm.log import ArmLogData
from nfdrive.io.arm.schemas import ArmLogMode

__all__ = ["ARM_STOP_MODES", "ArmEvent", "ArmStopEvent", "ArmSummary", "summarize_arm"]

#: Modes in which the arm holds still short of the goal.
ARM_STOP_MODES = frozenset(set(ArmLogMode) - {ArmLogMode.MOVING, ArmLogMode.REACHED})


@dataclass(frozen=True, slots=True)
class ArmStopEvent:
    """The arm entered a stop mode at this tick, for this reason (the tick's ``reason``)."""

    tick: int
    time_s: float
    mode: ArmLogMode
    reason: str


@dataclass(frozen=True, slots=True)
class ArmEvent:
    """An event of the log (``/nfdrive/event``), its time relative to the first tick."""

    time_s: float
    kind: str
    detail: str


@dataclass(frozen=True, slots=True, kw_only=True)
class ArmSummary(RunSummary):
    """What ``analyze`` reports about an arm log: :class:`RunSummary` (the path is the
    flange's, the clearance the links' to the obstacles), the flange's distance to the goal at
    the end, the stops with their reasons and the events."""

    final_distance_to_goal_m: float | None
    stops: tuple[ArmStopEvent, ...]
    events: tuple[ArmEvent, ...]


def _stops(data: ArmLogData) -> tuple[ArmStopEvent, ...]:
    time_s = data.time_s
    return tuple(
        ArmStopEvent(int(data.tick[i]), float(time_s[i]), data.mode[i], data.reason[i])
        for i in stop_indices(data.mode, ARM_STOP_MODES)
    )


def summarize_arm(data: ArmLogData) -> ArmSummary:
    """The summary of an arm log already read."""
    first_ns = int(data.stamp_ns[0]) if data.ticks else data.header.start_stamp_ns
    final_distance = float(data.distance_to_goal_m[-1]) if data.ticks else float("nan")
    return ArmSummary(
        **summary_fields(
            data,
            "arm",
            reached=[mode is ArmLogMode.REACHED for mode in data.mode],
            collided=any(mode is ArmLogMode.COLLIDED for mode in data.mode),
            steps_m=np.linalg.norm(np.diff(data.flange_m, axis=0), axis=1),
            clearance_m=data.min_clearance_m,
        ),
        final_distance_to_goal_m=final_distance if np.isfinite(final_distance) else None,
        stops=_stops(data),
        events=tuple(
            ArmEvent((event.stamp_ns - first_ns) / 1e9, event.kind, event.detail)
            for event in data.events
        ),
    )
