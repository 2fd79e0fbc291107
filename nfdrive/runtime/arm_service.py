"""The arm service: an arm driver, the arm controller (section IV) and the recorder on the
shared :class:`ControlLoop`, on the real-time or the virtual clock.

One tick: ``driver.read`` (joint positions, obstacles) -> stale-data check -> ``ArmController
.update`` (sphere field, time-to-contact, IK step within the joint limits) -> ``driver.write``
(joint position targets, CiA 402 cyclic synchronous position) -> recorder.

For a position-controlled arm "zero command" means holding the last commanded position (the
measured one before the first command; never a reading, which lags the command and may be
stale): that is what a fault, a stale reading, a collision and the shutdown send (a collapse or
a refused goal: the controller's hold). Outcomes as for the mobile base: reached, collision,
timeout, stopped (the arm held still for ``stall_timeout_s`` or the goal was refused), fault,
interrupted. With a log path every tick goes to MCAP (joints, flange, links and obstacles as a
Foxglove scene, sphere and arm-angle fields), off the loop's thread. Zenoh is not
wired to the arm yet.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nfdrive.control import ArmMode, ArmOutput
from nfdrive.control.factory import arm_controller
from nfdrive.drivers import Driver, DriverState, load_driver
from nfdrive.errors import ConfigError, DriverError, LogError
from nfdrive.interfaces_arm import ArmGoal, ArmObservation, JointCommand
from nfdrive.io.arm.log import ArmLayout
from nfdrive.io.arm.records import ArmRunHeader, ArmTickRecord
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.messages import ClockKind, EventRecord, Lifecycle
from nfdrive.kinematics import ArmModel, ArmPose, forward_kinematics
from nfdrive.runtime.clock import Clock, VirtualClock
from nfdrive.runtime.config import ArmConfig, config_table
from nfdrive.runtime.core import Outcome, RunResult, ServiceCore
from nfdrive.runtime.loop import ControlLoop
from nfdrive.runtime.sdnotify import SystemdNotifier
from nfdrive.runtime.timing import PeriodStats


class ArmDriver(Protocol):
    """What the arm service needs of a driver beyond the base API."""

    model: ArmModel

    def arm_goal(self) -> ArmGoal | None:
        """A goal the backend brings with it (a simulated scene's target), or None."""
        ...


#: Modes in which the arm holds still and waits (counted towards the stall timeout).
_HOLDING = (ArmMode.COLLAPSED, ArmMode.NO_SOLUTION, ArmMode.BLOCKED)
#: Goals the controller refuses outright.
_REFUSED = (ArmMode.UNREACHABLE, ArmMode.GOAL_IN_OBSTACLE)


@dataclass(slots=True)
class _ArmTally:
    path_length_m: float = 0.0
    min_clearance_m: float = math.inf
    last_flange: np.ndarray | None = None
    held_since_ns: int | None = None
    reach_time_ns: int | None = None
    mode: str = "moving"
    fault: str | None = None
    outcome: Outcome | None = None
    reason: str = ""


class ArmService(ServiceCore):
    """Runs the arm loop; ``request_stop`` (signal-safe) ends it with the arm held."""

    def __init__(
        self,
        config: ArmConfig,
        clock: Clock,
        *,
        log_path: Path | None = None,
        on_event: Callable[[EventRecord], None] | None = None,
        driver: Driver[Any, Any] | None = None,
        notifier: SystemdNotifier | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.virtual = isinstance(clock, VirtualClock)
        self.log_path = log_path if log_path is not None else config.log.path
        self.on_event = on_event
        if driver is None:
            cls = load_driver(config.driver)
            driver = cls(config.driver_options, None)  # type: ignore[call-arg]
        self.driver = driver
        self.driver_name = config.driver
        self.source = config.source
        model = getattr(driver, "model", None)
        if not isinstance(model, ArmModel):
            raise ConfigError(f"{config.source}: driver.name: {config.driver!r} names no arm model")
        self.model = model
        self.controller = arm_controller(config.controller, model)
        self.notifier = notifier
        self.state = Lifecycle.UNCONFIGURED
        self.stats = PeriodStats()
        self.goal: ArmGoal | None = None
        #: Events before the recorder opens (it opens at the first tick), for the log.
        self.events: list[EventRecord] = []
        self.last: ArmOutput | None = None
        self._hold: JointCommand | None = None
        self.recorder: McapRecorder | None = None
        self.log_error: str | None = None
        self._loop: ControlLoop | None = None
        self._stop_early = False
        self._tally = _ArmTally()
        self._max_age_ns = round(config.service.max_observation_age_s * 1e9)

    def request_stop(self) -> None:
        """End after the current tick."""
        self._stop_early = True
        if self._loop is not None:
            self._loop.request_stop()

    def run(self, duration_s: float | None = None) -> RunResult:
        """Run until the outcome is decided, or ``duration_s`` passes, or a stop request."""
        wall_start = time.perf_counter_ns()
        cfg = self.config.service
        tally = self._tally
        loop: ControlLoop | None = None
        end = None
        try:
            self.driver.configure()
            self.state = Lifecycle.INACTIVE
            self.goal = self._initial_goal()
            self.driver.activate()
            self.state = Lifecycle.ACTIVE
            loop = ControlLoop(self.clock, cfg.period_ns, notifier=self.notifier)
            self._loop = loop
            if self._stop_early:
                loop.request_stop()
            self._event(
                self.clock.now_ns(), "start", f"driver {self.config.driver}, goal {self.goal}"
            )

            def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
                self._tick(tick, now_ns, period_ns, work_start)
                return tally.outcome is None

            end = loop.run(
                step,
                duration_s=duration_s,
                timeout_s=cfg.timeout_s if self.virtual else None,
            )
        finally:
            self._shutdown()
        assert end is not None
        assert loop is not None
        if end.timed_out and tally.outcome is None:
            tally.outcome = Outcome.TIMEOUT
        if tally.outcome is None:
            tally.outcome = Outcome.INTERRUPTED
        wall_s = (time.perf_counter_ns() - wall_start) / 1e9
        flange = tally.last_flange if tally.last_flange is not None else np.full(3, math.nan)
        return RunResult(
            outcome=tally.outcome,
            reached=tally.reach_time_ns is not None,
            time_s=(end.end_ns - end.start_ns) / 1e9,
            reach_time_s=None
            if tally.reach_time_ns is None
            else (tally.reach_time_ns - end.start_ns) / 1e9,
            ticks=end.ticks,
            path_length_m=tally.path_length_m,
            min_clearance_m=tally.min_clearance_m,
            final_x_m=float(flange[0]),
            final_y_m=float(flange[1]),
            overruns=loop.deadlines.overruns,
            skipped_ticks=loop.deadlines.skipped,
            dropped_records=0,
            wall_time_s=wall_s,
            ticks_per_s=end.ticks / wall_s if wall_s > 0 else 0.0,
            loop=self.stats.summary(),
            fault=tally.fault or (tally.reason or None),
            arena=None,
            seed=None,
        )

    # -- one tick ------------------------------------------------------------------------------
    def _tick(self, tick: int, now_ns: int, period_ns: int, work_start: int) -> None:
        assert self.goal is not None
        try:
            observation: ArmObservation = self.driver.read(now_ns)
        except DriverError as exc:
            self._fault(now_ns, f"driver {self.config.driver}: {exc}")
            return
        hold = self._hold
        if hold is None:
            hold = JointCommand(observation.positions_rad.copy())
        age_ns = now_ns - observation.positions_stamp_ns
        if age_ns > self._max_age_ns:
            self._fault(
                now_ns,
                f"stale joint positions: {age_ns / 1e9:.3f} s old "
                f"(limit {self._max_age_ns / 1e9:.3f} s)",
            )
        out = self.controller.update(observation, self.goal, now_ns, period_ns / 1e9)
        self.last = out
        if observation.collided:
            command, mode = hold, "collided"
            self._set_outcome(now_ns, Outcome.COLLISION, "contact with an obstacle")
        elif self.state is Lifecycle.FAULT:
            command, mode = hold, "fault"
        else:
            command, mode = out.command, out.mode.value
        self._write(command)
        self._hold = JointCommand(np.array(command.positions_rad, dtype=np.float64))
        pose = self._account(now_ns, observation, out, mode)
        compute_ns = time.perf_counter_ns() - work_start
        self.stats.add(period_ns, compute_ns)
        if self.log_path is None:
            return
        if self.recorder is None:
            try:
                self.recorder = self._open_recorder(observation, now_ns)
            except LogError as exc:
                self._log_failed(exc)
                return
        record = ArmTickRecord(
            tick=tick,
            stamp_ns=now_ns + self.clock.log_offset_ns,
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
            positions_age_ns=age_ns,
            period_ns=period_ns,
            compute_ns=compute_ns,
            overruns=0 if self._loop is None else self._loop.deadlines.overruns,
            lifecycle=self.state,
            fault=self._tally.fault,
        )
        try:
            self.recorder.record(record)
        except LogError as exc:
            self._log_failed(exc)

    def _account(self, now_ns: int, obs: ArmObservation, out: ArmOutput, mode: str) -> ArmPose:
        tally = self._tally
        pose = forward_kinematics(self.model, obs.positions_rad)
        flange = pose.position_m
        if tally.last_flange is not None:
            tally.path_length_m += float(np.linalg.norm(flange - tally.last_flange))
        tally.last_flange = flange
        if math.isfinite(out.min_clearance_m):
            tally.min_clearance_m = min(tally.min_clearance_m, out.min_clearance_m)
        if mode != tally.mode:
            self._event(now_ns, mode, out.reason)
            tally.mode = mode
        if out.mode is ArmMode.REACHED and tally.reach_time_ns is None:
            tally.reach_time_ns = now_ns
            self._set_outcome(now_ns, Outcome.REACHED, "goal reached")
        elif out.mode in _REFUSED:
            tally.reason = out.reason
            self._set_outcome(now_ns, Outcome.STOPPED, f"goal refused: {out.reason}")
        if out.mode in _HOLDING:
            if tally.held_since_ns is None:
                tally.held_since_ns = now_ns
            elif self.virtual and (
                now_ns - tally.held_since_ns >= self.config.service.stall_timeout_s * 1e9
            ):
                tally.reason = out.reason
                self._set_outcome(now_ns, Outcome.STOPPED, f"held still: {out.reason}")
        else:
            tally.held_since_ns = None
        return pose

    # -- helpers -------------------------------------------------------------------------------
    def _open_recorder(self, obs: ArmObservation, now_ns: int) -> McapRecorder:
        assert self.log_path is not None
        assert self.goal is not None
        header = ArmRunHeader(
            robot_id=self.config.service.robot_id,
            rate_hz=self.config.service.rate_hz,
            clock=ClockKind.VIRTUAL if self.virtual else ClockKind.REALTIME,
            config_toml=self.config.text,
            effective_config=config_table(self.config),
            model=self.model,
            obstacles=obs.obstacles,
            goal_m=(self.goal.x_m, self.goal.y_m, self.goal.z_m),
            goal_tolerance_m=self.goal.tolerance_m,
            codebook=self.controller.codebook.copy(),
            start_stamp_ns=now_ns + self.clock.log_offset_ns,
        )
        recorder = McapRecorder(
            self.log_path,
            ArmLayout(header),
            block_when_full=self.virtual,
            queue_size=self.config.log.queue_size,
        )
        for event in self.events:
            recorder.event(event)
        self.events.clear()
        return recorder

    def _log_failed(self, exc: LogError) -> None:
        if self.recorder is not None:
            with contextlib.suppress(LogError):
                self.recorder.close()
        self.recorder = None
        self.log_path = None  # the disk is not going to empty by itself
        self.log_error = str(exc)
        self._event(self.clock.now_ns(), "log_failed", f"recording stopped: {exc}")

    def _initial_goal(self) -> ArmGoal:
        goal = self.config.goal
        if goal is None:
            arm_goal = getattr(self.driver, "arm_goal", None)
            goal = arm_goal() if callable(arm_goal) else None
        if not isinstance(goal, ArmGoal):
            raise self._missing_goal()
        return goal

    def _event(self, now_ns: int, kind: str, detail: str) -> None:
        record = EventRecord(now_ns + self.clock.log_offset_ns, kind, detail)
        if self.recorder is not None:
            with contextlib.suppress(LogError):  # a failed log shows at the next record
                self.recorder.event(record)
        elif self.log_path is not None:
            self.events.append(record)  # until the recorder opens at the first tick
        if self.on_event is not None:
            self.on_event(record)

    def _shutdown(self) -> None:
        if self.notifier is not None:
            self.notifier.notify("STOPPING=1")
        try:
            if self.driver.state is DriverState.ACTIVE and self._hold is not None:
                with contextlib.suppress(DriverError):  # closing anyway: the drive holds too
                    self.driver.write(self._hold)
        finally:
            try:
                self.driver.close()
            finally:
                if self.state is not Lifecycle.FAULT:
                    self.state = Lifecycle.STOPPED
                if self.recorder is not None:
                    try:
                        self.recorder.close()
                    except LogError as exc:
                        self.log_error = str(exc)
