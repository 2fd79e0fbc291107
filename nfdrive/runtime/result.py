"""How a run of the service ends: its tally tick by tick, its outcome and its result (what
``nfdrive sim`` prints)."""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nfdrive.runtime.kind import Judgement
from nfdrive.runtime.loop import LoopEnd
from nfdrive.runtime.timing import Deadlines


class Outcome(enum.Enum):
    """How a run ended."""

    REACHED = "reached"
    COLLISION = "collision"
    TIMEOUT = "timeout"
    #: The robot stood still with no way on for ``stall_timeout_s`` (the peak collapsed, an
    #: arm held), or its goal was refused.
    STOPPED = "stopped"
    FAULT = "fault"
    #: Stopped from outside (signal, ``--duration``) before any of the above.
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class RunResult:
    """What ``nfdrive sim`` prints: the outcome and the numbers of the run.

    ``final_x_m``/``final_y_m`` are where the robot ended (an arm: its flange); ``fault`` says
    why the run ended short of the goal, where it did (a fault, a refused goal, holding still).
    """

    outcome: Outcome
    reached: bool
    time_s: float
    reach_time_s: float | None
    ticks: int
    path_length_m: float
    min_clearance_m: float
    final_x_m: float
    final_y_m: float
    overruns: int
    skipped_ticks: int
    dropped_records: int
    wall_time_s: float
    ticks_per_s: float
    loop: dict[str, float]
    fault: str | None
    arena: str | None
    seed: int | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["outcome"] = self.outcome.value
        for key, value in out.items():
            if isinstance(value, float) and not math.isfinite(value):
                out[key] = None
        return out


class RunTally:
    """What a run has done so far, tick by tick, as the kind judges each (path, clearance, the
    goal reached or refused, standing still), and the outcome once it is decided; ``event``
    announces a change of mode and the outcome."""

    def __init__(self, event: Callable[[int, str, str], None], stall_timeout_ns: float | None):
        self._event = event
        #: After this long standing still with no way on, the run ends (None: never, in real
        #: time, where an operator decides).
        self._stall_timeout_ns = stall_timeout_ns
        self.path_length_m = 0.0
        self.min_clearance_m = math.inf
        self.xy = (math.nan, math.nan)
        self.stalled_since_ns: int | None = None
        self.reach_time_ns: int | None = None
        self.mode = "moving"
        self.fault: str | None = None
        #: Why the robot stopped of its own accord (a refused goal, holding still), if it did.
        self.reason: str | None = None
        self.outcome: Outcome | None = None

    def account(self, now_ns: int, judged: Judgement, mode: str) -> None:
        """One tick, in ``mode`` (the service's), as the kind judged it."""
        self.path_length_m += judged.step_m
        self.xy = (judged.x_m, judged.y_m)
        if math.isfinite(judged.clearance_m):
            self.min_clearance_m = min(self.min_clearance_m, judged.clearance_m)
        for kind, detail in judged.events:
            self._event(now_ns, kind, detail)
        if mode != self.mode:
            if judged.mode_event is not None:
                self._event(now_ns, str(mode), judged.mode_event)
            self.mode = mode
        if judged.reached is not None and self.reach_time_ns is None:
            self.reach_time_ns = now_ns
            self.decide(now_ns, Outcome.REACHED, judged.reached)
        elif judged.refused is not None:
            self.reason = judged.refused
            self.decide(now_ns, Outcome.STOPPED, f"goal refused: {judged.refused}")
        if judged.holding is None:
            self.stalled_since_ns = None
        elif self.stalled_since_ns is None:
            self.stalled_since_ns = now_ns
        elif (
            self._stall_timeout_ns is not None
            and now_ns - self.stalled_since_ns >= self._stall_timeout_ns
        ):
            self.reason = judged.hold_reason
            self.decide(now_ns, Outcome.STOPPED, judged.holding)

    def new_goal(self) -> None:
        """A new goal: not reached yet (a run that had reached its goal goes on)."""
        self.reach_time_ns = None
        if self.outcome is Outcome.REACHED:
            self.outcome = None

    def decide(self, now_ns: int, outcome: Outcome, detail: str) -> None:
        """The run's outcome, if none was decided yet (announced by an event)."""
        if self.outcome is None:
            self.outcome = outcome
            self._event(now_ns, f"outcome_{outcome.value}", detail)

    def result(self, end: LoopEnd, deadlines: Deadlines, wall_s: float, **fields: Any) -> RunResult:
        """The run's result at its ``end`` (``fields``: the telemetry's and the kind's)."""
        if self.outcome is None:
            self.outcome = Outcome.TIMEOUT if end.timed_out else Outcome.INTERRUPTED
        reach = self.reach_time_ns
        return RunResult(
            outcome=self.outcome,
            reached=reach is not None,
            time_s=(end.end_ns - end.start_ns) / 1e9,
            reach_time_s=None if reach is None else (reach - end.start_ns) / 1e9,
            ticks=end.ticks,
            path_length_m=self.path_length_m,
            min_clearance_m=self.min_clearance_m,
            final_x_m=self.xy[0],
            final_y_m=self.xy[1],
            overruns=deadlines.overruns,
            skipped_ticks=deadlines.skipped,
            wall_time_s=wall_s,
            ticks_per_s=end.ticks / wall_s if wall_s > 0 else 0.0,
            fault=self.fault or self.reason,
            **fields,
        )
