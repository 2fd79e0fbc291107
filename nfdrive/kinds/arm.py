"""The 7-DOF arm as a robot kind (section IV): joint positions and an obstacle model in, joint
position targets out (CiA 402 cyclic synchronous position).

Its config has no ``[robot]`` (the arm's model comes with the driver's options);
``[controller]`` holds the arm controller's parameters and ``[goal]`` is ``x_m, y_m, z_m,
tolerance_m`` in the base frame. The gate is the stale-data rule on the joint positions; for a
position-controlled arm the stop command is "hold the last commanded position" (the measured
one before the first command; never a reading, which lags the command and may be stale): that
is what a fault, a stale reading, a collision, the e-stop, ``cmd/stop`` and the shutdown send.
Its records and log are :mod:`nfdrive.io.arm`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from nfdrive.control import ArmController, ArmControlParams, ArmOutput
from nfdrive.drivers.base import ArmDriver
from nfdrive.errors import ConfigError
from nfdrive.interfaces import ArmGoal, ArmObservation, JointCommand
from nfdrive.io.arm.log import ArmLayout
from nfdrive.io.arm.records import (
    ArmRunHeader,
    ArmTickRecord,
    arm_field_message,
    live_state_message,
    status_message,
)
from nfdrive.io.arm.schemas import ArmLogMode
from nfdrive.io.layouts import LogLayout
from nfdrive.io.messages import ClockKind, Message
from nfdrive.kinematics import ArmModel, ArmPose, forward_kinematics
from nfdrive.runtime.commands import CommandError, goal_request
from nfdrive.runtime.config import Config, config_table
from nfdrive.runtime.kind import ConfigTables, Controller, Judgement, RobotKind, Tunable

__all__ = ["ArmConfig", "ArmGoals", "ArmKind"]


@dataclass(frozen=True, kw_only=True)
class ArmConfig(Config):
    """An arm's config: the common tables, the arm controller's parameters and the goal."""

    controller: ArmControlParams
    goal: ArmGoal | None


#: Controller parameters settable at run time: name -> (low, low included, high). Each is read
#: at every tick (the fields' own parameters and the codebook are fixed at start).
TUNABLE: dict[str, Tunable] = {
    "cruise_speed_mps": (0.0, False, 1.0),
    "speed_beta": (0.0, False, 20.0),
    "target_gain": (0.0, False, 10.0),
    "obstacle_level": (-100.0, True, 0.0),
    "clearance_m": (0.0, True, 0.2),
    "contact_horizon_m": (0.0, False, 1.0),
    "influence_m": (0.0, True, 1.0),
}

#: Modes in which the arm holds still and waits (counted towards the stall timeout), and the
#: goals the controller refuses outright.
_HOLDING = (ArmLogMode.COLLAPSED, ArmLogMode.NO_SOLUTION, ArmLogMode.BLOCKED)
_REFUSED = (ArmLogMode.UNREACHABLE, ArmLogMode.GOAL_IN_OBSTACLE)


#: The tolerance of a new goal that names none before any goal was set, m.
DEFAULT_TOLERANCE_M = 0.01


class ArmGoals:
    """``cmd/goal`` for an arm: ``{"x_m": X, "y_m": Y, "z_m": Z, "tolerance_m": T}`` in the base
    frame (tolerance optional: the current goal's), within the arm's reach."""

    def __init__(self, model: ArmModel, cruise_speed_mps: float, period_s: float) -> None:
        self.model = model
        self.cruise_speed_mps = cruise_speed_mps
        self.period_s = period_s

    @property
    def reach_m(self) -> float:
        """How far from the shoulder the flange can be: the upper arm, forearm and hand."""
        model = self.model
        return model.d_se_m + model.d_ew_m + model.d_wf_m

    def tolerance_bounds_m(self) -> tuple[float, float]:
        """From half a tick's travel at the cruise speed (the flange cannot step over the goal)
        to the arm's reach (a larger ball holds everything the arm can reach)."""
        low = 0.5 * self.cruise_speed_mps * self.period_s
        return low, max(low, self.reach_m)

    def parse(self, request: dict[str, Any], current: Any) -> tuple[ArmGoal, Message]:
        """The goal of ``request``; CommandError naming the key that is wrong."""
        (x, y, z), tolerance = goal_request(
            request, ("x_m", "y_m", "z_m"), self.tolerance_bounds_m()
        )
        distance = math.dist((x, y, z), (0.0, 0.0, self.model.d_bs_m))
        if distance > self.reach_m:
            raise CommandError(
                f"goal ({x}, {y}, {z}) is outside the arm's reach: {distance:.3f} m from the "
                f"shoulder, the {self.model.name} reaches {self.reach_m:.3f} m"
            )
        if tolerance is None:
            tolerance = current.tolerance_m if isinstance(current, ArmGoal) else DEFAULT_TOLERANCE_M
        goal = ArmGoal(x, y, z, float(tolerance))
        return goal, {"x_m": x, "y_m": y, "z_m": z, "tolerance_m": goal.tolerance_m}


@runtime_checkable
class Reacher(Controller, Protocol):
    """An arm controller: a :class:`~nfdrive.runtime.kind.Controller` with its sphere's
    codebook (for the log's header)."""

    codebook: Any


class ArmKind(
    RobotKind[ArmConfig, ArmObservation, JointCommand, ArmGoal, ArmTickRecord, ArmDriver]
):
    """The 7-DOF arm (see the module docstring)."""

    name = "arm"
    driver_base = ArmDriver
    config_type = ArmConfig
    tables = ()
    layout_type = ArmLayout
    telemetry: ClassVar[Mapping[str, Callable[[Any], Message]]] = {
        "state": live_state_message,
        "field": arm_field_message,
    }
    collision_detail = "contact with an obstacle"

    def __init__(self, config: ArmConfig, driver: ArmDriver, controller: Controller | None) -> None:
        self.model = driver.model
        super().__init__(config, driver, controller)
        if not isinstance(self.controller, Reacher):
            raise TypeError(f"{self.controller!r}: an arm controller has a codebook")
        self.reacher: Reacher = self.controller
        self._max_age_ns = round(config.service.max_observation_age_s * 1e9)
        #: The last commanded targets: what a stop holds.
        self._hold: JointCommand | None = None
        self._last_flange: Any = None
        self._pose: ArmPose | None = None

    @classmethod
    def parse_config(cls, tables: ConfigTables) -> ArmConfig:
        """``[controller]`` (the arm controller's) and ``[goal]`` (with ``z_m``)."""
        if tables.ranges is not None:
            raise ConfigError(
                f"{tables.where.file}: driver.ranges: an arm driver takes no range source"
            )
        return ArmConfig(
            **tables.common,
            controller=tables.parse(ArmControlParams, "controller"),
            goal=tables.optional(ArmGoal, "goal"),
        )

    def make_controller(self) -> Controller:
        """The arm controller for the driver's model."""
        return ArmController(self.config.controller, self.model)

    # -- goals and commands ------------------------------------------------------------------
    def initial_goal(self) -> ArmGoal | None:
        """``[goal]``, or the scene's."""
        return self.config.goal or self.driver.suggested_goal()

    def goals(self, goal: ArmGoal | None) -> ArmGoals:
        """Goals within the arm's reach."""
        config = self.config
        return ArmGoals(
            self.model, config.controller.cruise_speed_mps, config.service.period_ns / 1e9
        )

    def holding_place(self, observation: ArmObservation) -> ArmGoal:
        """Where the flange is, within :data:`DEFAULT_TOLERANCE_M`."""
        x, y, z = (
            float(v) for v in forward_kinematics(self.model, observation.positions_rad).position_m
        )
        return ArmGoal(x, y, z, DEFAULT_TOLERANCE_M)

    def tunables(self) -> dict[str, Tunable]:
        """:data:`TUNABLE`."""
        return dict(TUNABLE)

    # -- one tick ----------------------------------------------------------------------------
    def gate(
        self,
        out: ArmOutput,
        observation: ArmObservation,
        now_ns: int,
        period_s: float,
        paused: bool,
    ) -> tuple[JointCommand, str | None]:
        """Stale joint positions fault (and hold); ``paused`` holds too."""
        age_ns = now_ns - observation.positions_stamp_ns
        fault = None
        if age_ns > self._max_age_ns:
            fault = (
                f"stale joint positions: {age_ns / 1e9:.3f} s old "
                f"(limit {self._max_age_ns / 1e9:.3f} s)"
            )
        if paused:
            hold = self.stop(observation)
            assert hold is not None
            return hold, fault
        return out.command, fault

    def stop(self, observation: ArmObservation | None) -> JointCommand | None:
        """The last commanded targets, or the measured position before the first command."""
        if self._hold is not None:
            return self._hold
        return None if observation is None else JointCommand(observation.positions_rad.copy())

    def sent(self, command: JointCommand) -> None:
        """Held from now on, when a stop comes."""
        self._hold = JointCommand(np.array(command.positions_rad, dtype=np.float64))

    def mode(self, out: ArmOutput) -> str:
        """The arm controller's mode."""
        return ArmLogMode(out.mode.value)

    def judge(
        self,
        tick: int,
        observation: ArmObservation,
        out: ArmOutput,
        mode: str,
        command: JointCommand,
    ) -> Judgement:
        """The flange's path, the links' clearance, the goal reached or refused, holding
        still with no way on."""
        pose = forward_kinematics(self.model, observation.positions_rad)
        self._pose = pose
        flange = pose.position_m
        last = self._last_flange
        step_m = 0.0 if last is None else float(np.linalg.norm(flange - last))
        self._last_flange = flange
        holding = mode in _HOLDING
        return Judgement(
            step_m=step_m,
            x_m=float(flange[0]),
            y_m=float(flange[1]),
            clearance_m=out.min_clearance_m,
            mode_event=out.reason,
            reached="goal reached" if mode == ArmLogMode.REACHED else None,
            refused=out.reason if mode in _REFUSED else None,
            holding=f"held still: {out.reason}" if holding else None,
            hold_reason=out.reason if holding else None,
        )

    def record(
        self,
        tick: int,
        now_ns: int,
        stamp_ns: int,
        observation: ArmObservation,
        goal: ArmGoal,
        out: ArmOutput,
        mode: str,
        command: JointCommand,
        health: dict[str, Any],
    ) -> ArmTickRecord:
        """Joints measured and commanded, links, flange, both fields."""
        pose = self._pose
        assert pose is not None, "judge() comes first"
        return ArmTickRecord(
            tick=tick,
            stamp_ns=stamp_ns,
            positions_rad=observation.positions_rad.copy(),
            command_rad=command.positions_rad.copy(),
            points_m=pose.points_m,
            flange_rotation=pose.rotation,
            arm_angle_rad=out.arm_angle_rad,
            activation=out.activation.copy(),
            stimulus=out.stimulus.copy(),
            arm_angle_activation=out.arm_angle_activation.copy(),
            arm_angle_stimulus=out.arm_angle_stimulus.copy(),
            selected_index=out.selected_index,
            direction=out.direction.copy(),
            peak_activation=out.peak_activation,
            speed_factor=out.speed_factor,
            mode=mode,
            reason=out.reason,
            distance_to_goal_m=out.distance_to_goal_m,
            min_clearance_m=out.min_clearance_m,
            positions_age_ns=now_ns - observation.positions_stamp_ns,
            goal=goal,
            **health,
        )

    def held_in_fault(self, last: ArmTickRecord) -> dict[str, Any]:
        """Holding the last commanded targets (the record's own); no observation this tick."""
        return {"mode": ArmLogMode.FAULT, "observed": False}

    def stop_record(self, last: ArmTickRecord, tick: int, stamp_ns: int) -> None:
        """None: the stop holds the last command, which the log already shows."""
        return

    # -- the run's log and the operator's view -----------------------------------------------
    def layout(
        self, observation: ArmObservation, goal: ArmGoal, start_stamp_ns: int, clock: ClockKind
    ) -> LogLayout[Any, Any]:
        """The run header: the arm's model, the obstacles, the goal, the sphere's codebook."""
        config = self.config
        return ArmLayout(
            ArmRunHeader(
                robot_id=config.service.robot_id,
                rate_hz=config.service.rate_hz,
                clock=clock,
                config_toml=config.text,
                effective_config=config_table(config, for_log=True),
                model=self.model,
                obstacles=observation.obstacles,
                goal_m=(goal.x_m, goal.y_m, goal.z_m),
                goal_tolerance_m=goal.tolerance_m,
                codebook=np.array(self.reacher.codebook, dtype=np.float64),
                start_stamp_ns=start_stamp_ns,
            )
        )

    def tick_status(self, last: ArmTickRecord, goal: ArmGoal) -> Message:
        """Flange, goal, distance, peak, joints."""
        out = status_message(last)
        out["goal"] = {
            "x_m": goal.x_m,
            "y_m": goal.y_m,
            "z_m": goal.z_m,
            "tolerance_m": goal.tolerance_m,
        }
        return out

    def describe(self, last: ArmTickRecord) -> tuple[str, str]:
        """``flange=(x, y, z)`` and the arm angle."""
        x, y, z = (float(v) for v in last.points_m[-1])
        return (
            f"flange=({x:6.3f}, {y:6.3f}, {z:6.3f} m)",
            f"arm angle {math.degrees(last.arm_angle_rad):+6.1f} deg",
        )

    # -- the run -----------------------------------------------------------------------------
    def restarted(self) -> None:
        """The drives hold where they stand after a restart: so does the next stop."""
        self._hold = None
        super().restarted()

    def resumed(self) -> None:
        """The controller steps on from where the arm stands, not from where its field went
        while the arm held (its last targets were never sent)."""
        self.controller.reset()
