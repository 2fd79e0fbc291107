"""A way out instead of a stop: recovery manoeuvres around a planar controller.

When the field's peak collapses the controller commands zero and the robot would stand there
for good. :class:`RecoveringController` wraps any planar controller (planner suffix
``+recover`` in the benchmark) and, once the collapse has lasted ``collapse_s``, tries in turn:

1. **rotate in place** (up to a full turn at ``turn_rate_radps``): a lidar narrower than 360
   degrees re-scans what it could not see, the obstacle memory fills in, and the field
   decides again; the turn ends as soon as the inner controller has a peak again;
2. **back out along the visited path** by ``backout_m``: the places the robot came through were
   free for its disk, so reversing along them is the one motion known to be safe without
   seeing behind; the visited-places memory then steers the field away from the dead end.

The attempts alternate, ``max_attempts`` in all. The inner controller is updated every tick
during a manoeuvre (its memories keep learning); only its command is replaced. After the last
attempt the wrapper passes the collapse through (zero command) and :attr:`gave_up` says why;
the service then ends the run as "stopped" after its stall timeout.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import Any

from nfdrive.control.planar import PlanarMode, PlanarOutput
from nfdrive.control.wrapped import WrappedController
from nfdrive.geometry import wrap_angle
from nfdrive.interfaces import Goal2D, PlanarObservation, VelocityCommand, require


@dataclass(frozen=True, slots=True)
class RecoveryParams:
    """When and how the wrapper tries a way out."""

    #: A collapse this long starts an attempt (s).
    collapse_s: float = 1.0
    #: Attempts before giving up (rotate, back out, rotate, ...).
    max_attempts: int = 4
    #: Turn rate of the re-scan (rad/s).
    turn_rate_radps: float = 1.0
    #: How far to reverse along the visited path (m), and how fast (m/s).
    backout_m: float = 1.0
    backout_speed_mps: float = 0.25
    #: Heading gain while reversing (1/s), and the heading error above which the robot turns
    #: on the spot before it reverses (rad): a chord of 0.1 m then leaves the path by 5 mm.
    backout_gain_per_s: float = 2.0
    align_rad: float = 0.05
    #: Breadcrumbs of the visited path are kept this far apart (m).
    crumb_m: float = 0.1

    def __post_init__(self) -> None:
        for name in (
            "collapse_s",
            "turn_rate_radps",
            "backout_m",
            "backout_speed_mps",
            "backout_gain_per_s",
            "align_rad",
            "crumb_m",
        ):
            value = getattr(self, name)
            require(0.0 < value < math.inf, name, "a positive finite number", value)
        require(self.max_attempts >= 0, "max_attempts", "an integer >= 0", self.max_attempts)


class Manoeuvre(enum.Enum):
    """What the wrapper is doing instead of the inner controller."""

    ROTATE = "rotate"
    BACK_OUT = "back_out"


class RecoveringController(WrappedController):
    """A planar controller with bounded recovery manoeuvres on a lasting collapse."""

    def __init__(self, inner: Any, params: RecoveryParams | None = None) -> None:
        super().__init__(inner)
        self.recovery = params if params is not None else RecoveryParams()
        self.attempts = 0
        #: Why the wrapper stopped trying (None while it has attempts left or never needed them).
        self.gave_up: str | None = None
        #: Every attempt started: (time ns, manoeuvre).
        self.log: list[tuple[int, Manoeuvre]] = []
        #: What happened since :meth:`take_events` was last called, for the service's events:
        #: "recovering: rotate (attempt 1 of 4)", "stopped: peak collapsed after ...".
        self._events: list[str] = []
        self._crumbs: list[tuple[float, float]] = []
        self._collapsed_since_ns: int | None = None
        self._active: Manoeuvre | None = None
        self._turned_rad = 0.0
        self._last_yaw: float | None = None
        self._started_ns = 0
        #: The crumbs to reverse through, the next one first.
        self._backout_path: list[tuple[float, float]] = []

    def reset(self) -> None:
        """Reset the inner controller and every attempt."""
        self.inner.reset()
        self.attempts, self.gave_up = 0, None
        self.log.clear()
        self._events.clear()
        self._crumbs.clear()
        self._collapsed_since_ns, self._active = None, None
        self._last_yaw = None
        self._backout_path = []

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> PlanarOutput:
        """The inner controller's tick, its command replaced during a manoeuvre."""
        out: PlanarOutput = self.inner.update(observation, goal, now_ns, period_s)
        pose = observation.pose
        self._drop_crumb(pose.x_m, pose.y_m)
        if self._active is None:
            if out.mode is not PlanarMode.COLLAPSED:
                self._collapsed_since_ns = None
                return out
            if self._collapsed_since_ns is None:
                self._collapsed_since_ns = now_ns
            if now_ns - self._collapsed_since_ns < self.recovery.collapse_s * 1e9:
                return out
            if self.attempts >= self.recovery.max_attempts:
                if self.gave_up is None:
                    self.gave_up = (
                        f"peak collapsed after {self.attempts} recovery attempts "
                        f"({', '.join(m.value for _, m in self.log) or 'none allowed'})"
                    )
                    self._events.append(f"stopped: {self.gave_up}")
                return out
            self._start(now_ns, pose.x_m, pose.y_m)
        command = self._steer(observation, out, now_ns)
        if command is None:  # the manoeuvre is over: the inner controller has the robot again
            self._active, self._collapsed_since_ns = None, None
            return out
        return dataclasses.replace(out, command=command, mode=PlanarMode.MOVING)

    # -- manoeuvres ---------------------------------------------------------------------------
    def _drop_crumb(self, x_m: float, y_m: float) -> None:
        if self._active is Manoeuvre.BACK_OUT:
            return  # reversing retraces the crumbs, it does not lay new ones
        last = self._crumbs[-1] if self._crumbs else None
        if last is None or math.hypot(x_m - last[0], y_m - last[1]) >= self.recovery.crumb_m:
            self._crumbs.append((x_m, y_m))

    def _start(self, now_ns: int, x_m: float, y_m: float) -> None:
        back_out = self.attempts % 2 == 1 and len(self._crumbs) >= 2
        self.attempts += 1
        self._started_ns = now_ns
        if back_out:
            self._active = Manoeuvre.BACK_OUT
            # The crumbs of the last backout_m of the path, walked backwards; the last of them
            # stays the path's end.
            walked, prev = 0.0, (x_m, y_m)
            path: list[tuple[float, float]] = []
            while len(self._crumbs) > 1 and walked < self.recovery.backout_m:
                crumb = self._crumbs.pop()
                walked += math.hypot(crumb[0] - prev[0], crumb[1] - prev[1])
                path.append(crumb)
                prev = crumb
            self._crumbs.append(path[-1])
            self._backout_path = path
        else:
            self._active = Manoeuvre.ROTATE
            self._turned_rad, self._last_yaw = 0.0, None
        self.log.append((now_ns, self._active))
        self._events.append(
            f"recovering: {self._active.value} "
            f"(attempt {self.attempts} of {self.recovery.max_attempts})"
        )

    def take_events(self) -> list[str]:
        """The attempts started and the giving up since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def _steer(
        self, observation: PlanarObservation, out: PlanarOutput, now_ns: int
    ) -> VelocityCommand | None:
        q, pose = self.recovery, observation.pose
        elapsed_s = (now_ns - self._started_ns) * 1e-9
        if self._active is Manoeuvre.ROTATE:
            if self._last_yaw is not None:
                self._turned_rad += abs(wrap_angle(pose.yaw_rad - self._last_yaw))
            self._last_yaw = pose.yaw_rad
            # Over when the field has a peak again (after a first step), or after a full
            # turn; a robot that cannot turn gives up on it after twice the turn's time.
            if out.mode is not PlanarMode.COLLAPSED and self._turned_rad > 0.0:
                return None
            if self._turned_rad >= 2.0 * math.pi or elapsed_s > 4.0 * math.pi / q.turn_rate_radps:
                return None
            return VelocityCommand(0.0, q.turn_rate_radps)
        path = self._backout_path
        while path and math.hypot(path[0][0] - pose.x_m, path[0][1] - pose.y_m) < 0.5 * q.crumb_m:
            path.pop(0)
        if not path or elapsed_s > 3.0 * q.backout_m / q.backout_speed_mps:
            return None
        dx, dy = path[0][0] - pose.x_m, path[0][1] - pose.y_m
        # Reversing: turn on the spot until the rear (heading + pi) points at the next crumb,
        # then back straight to it, so the disk moves along the chords of the visited path
        # (turning on the spot cannot touch anything; an arc could leave the path).
        error = wrap_angle(math.atan2(dy, dx) - (pose.yaw_rad + math.pi))
        turn = max(-q.turn_rate_radps, min(q.turn_rate_radps, q.backout_gain_per_s * error))
        if abs(error) > q.align_rad:
            return VelocityCommand(0.0, turn)
        return VelocityCommand(-q.backout_speed_mps, turn)
