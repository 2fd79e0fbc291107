"""The service: drivers, controller, safety filter and recorder on one loop.

One tick, in this order, owned by the loop::

    driver.read(now)                      -> observation
    controller.update(obs, goal, now, dt) -> command        (stimulus -> field -> readout)
    safety.filter(command, obs, now, dt)  -> command        (stale data, limits)
    driver.write(command)
    recorder.record(tick)                 -> queue; encoded and written on another thread

The loop runs on absolute deadlines (``next += period``) on a :class:`MonotonicClock`, counting
overruns, or on a :class:`VirtualClock` as fast as the CPU goes, deterministic for a seed.

Lifecycle: UNCONFIGURED -> INACTIVE (driver configured) -> ACTIVE (commanding) -> STOPPED at
the end; FAULT when a driver fails or data goes stale: the command is zero at once and stays
zero. Recovery is explicit and never moves the robot by itself: ``cmd/reset`` clears the fault
(and the e-stop latch), starting a faulted driver again, and leaves the robot stopped; it is
answered once that has been tried. ``cmd/resume`` (or a new goal) moves it; a resume while
latched or faulted is refused with the reason. A fault whose cause persists (data still stale)
comes back on the next tick. The e-stop is latched by the desk on the caller's thread and
applied at the start of the next tick, before any queued command.

With Zenoh on (``nfdrive run``), state and telemetry go out through :class:`ZenohLink` and
commands come in through :class:`CommandDesk`, both off the control thread.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nfdrive.control import PlanarMode, PlanarOutput
from nfdrive.control.factory import planar_controller
from nfdrive.drivers import Driver, DriverState, load_driver
from nfdrive.drivers.ranges import RangeComposedDriver
from nfdrive.drivers.registry import load_range_source
from nfdrive.errors import ConfigError, DriverError, LogError
from nfdrive.interfaces import Goal2D, PlanarObservation, VelocityCommand, WorldGeometry
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.messages import ClockKind, EventRecord, Lifecycle, Message
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.records import RunHeader, TickRecord
from nfdrive.io.planar.schemas import Mode
from nfdrive.io.zenoh_link import ZenohLink, error_message
from nfdrive.runtime.clock import Clock, VirtualClock
from nfdrive.runtime.commands import Command, CommandDesk, CommandKind, Workspace
from nfdrive.runtime.config import Config, config_table
from nfdrive.runtime.core import Outcome, RunResult, ServiceCore
from nfdrive.runtime.loop import ControlLoop
from nfdrive.runtime.safety import SafetyFilter
from nfdrive.runtime.sdnotify import SystemdNotifier
from nfdrive.runtime.timing import Deadlines, PeriodStats


@dataclass(frozen=True, slots=True)
class Status:
    """A snapshot for status lines and monitors."""

    tick: int
    time_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    distance_to_goal_m: float
    linear_mps: float
    angular_radps: float
    peak_activation: float
    mode: Mode
    state: Lifecycle
    overruns: int
    period_p99_ms: float
    dropped: int
    fault: str | None


@dataclass(slots=True)
class _Tally:
    path_length_m: float = 0.0
    min_clearance_m: float = math.inf
    last_xy: tuple[float, float] | None = None
    stalled_since_ns: int | None = None
    reach_time_ns: int | None = None
    mode: Mode = Mode.MOVING
    fault: str | None = None
    outcome: Outcome | None = None
    events: list[EventRecord] = field(default_factory=list)


_CONTROLLER_MODE = {
    PlanarMode.MOVING: Mode.MOVING,
    PlanarMode.COLLAPSED: Mode.COLLAPSED,
    PlanarMode.REACHED: Mode.REACHED,
}


def create_driver(config: Config) -> Driver[Any, Any]:
    """Instantiate the configured driver (not yet configured), joined with its range source
    when ``[driver] ranges`` names one."""
    cls = load_driver(config.driver)

    def make() -> Driver[Any, Any]:
        driver: Driver[Any, Any] = cls(config.driver_options, config.robot)  # type: ignore[call-arg]
        return driver

    if config.ranges is None:
        return make()
    source = load_range_source(config.ranges)(config.ranges_options, config.robot)
    return RangeComposedDriver(make(), source, make)


__all__ = ["Outcome", "RunResult", "Service", "Status", "create_driver"]


class Service(ServiceCore):
    """Runs the loop; ``request_stop`` (signal-safe) ends it cleanly: zero command, log closed."""

    def __init__(
        self,
        config: Config,
        clock: Clock,
        *,
        log_path: Path | None = None,
        on_status: Callable[[Status], None] | None = None,
        on_event: Callable[[EventRecord], None] | None = None,
        driver: Driver[Any, Any] | None = None,
        zenoh: bool = False,
        notifier: SystemdNotifier | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.virtual = isinstance(clock, VirtualClock)
        self.log_path = log_path if log_path is not None else config.log.path
        if self.log_path is not None:
            folder = self.log_path.parent
            if not (folder.is_dir() and os.access(folder, os.W_OK)):
                raise ConfigError(
                    f"log: cannot write {self.log_path}: {folder} is not a writable folder"
                )
        self.on_status = on_status
        self.on_event = on_event
        self.driver = driver if driver is not None else create_driver(config)
        self.driver_name = config.driver
        self.source = config.source
        self.controller = planar_controller(config.controller, config.robot, config.plus)
        self.safety = SafetyFilter(config.robot, round(config.service.max_observation_age_s * 1e9))
        self.state = Lifecycle.UNCONFIGURED
        self.stats = PeriodStats()
        self.recorder: McapRecorder | None = None
        self.link: ZenohLink | None = None
        self.use_zenoh = zenoh and config.zenoh.enabled
        self.notifier = notifier
        self.desk = CommandDesk(
            config.workspace,
            config.robot.max_linear_mps,
            config.controller,
            config.service.period_ns / 1e9,
        )
        self.goal: Goal2D | None = None
        self.paused = False
        self.estop = False
        self._loop: ControlLoop | None = None
        self._stop_early = False
        self._tally = _Tally()
        self._last: TickRecord | None = None
        self._deadlines: Deadlines | None = None
        self._next_diagnostics_ns = 0
        self._next_counters_ns = 0
        self._counters: dict[str, int | float | str] = {}
        #: Why recording stopped, if it failed (the run goes on without a log).
        self.log_error: str | None = None

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick (safe from a signal handler)."""
        self._stop_early = True
        if self._loop is not None:
            self._loop.request_stop()

    # -- the loop -----------------------------------------------------------------------------
    def run(
        self, duration_s: float | None = None, *, hold_at_goal: bool | None = None
    ) -> RunResult:
        """Run until the outcome is decided (virtual clock), or until stopped (real time).

        ``hold_at_goal``: keep the loop running (zero command) after the goal is reached, as
        the daemon does; default True in real time, False on the virtual clock.
        """
        hold = (not self.virtual) if hold_at_goal is None else hold_at_goal
        wall_start = time.perf_counter_ns()
        cfg = self.config.service
        driver = self.driver
        tally = self._tally
        start_ns = self.clock.now_ns()
        next_status_ns = start_ns
        loop: ControlLoop | None = None

        def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
            assert loop is not None
            self._apply_commands(now_ns)
            self._tick(tick, now_ns, period_ns, loop.deadlines.overruns, work_start)
            outcome = tally.outcome
            return outcome is None or (outcome is Outcome.REACHED and hold)

        def after(ticks: int, now_ns: int) -> None:
            nonlocal next_status_ns
            self._share(now_ns)
            if self.on_status is not None and now_ns >= next_status_ns:
                next_status_ns += round(cfg.status_period_s * 1e9)
                self.on_status(self.status(ticks, now_ns - start_ns))

        end = None
        try:
            driver.configure()
            self.state = Lifecycle.INACTIVE
            self.goal = self._initial_goal()
            if self.desk.workspace is None:
                self.desk.workspace = self._default_workspace(self.goal)
            if self.use_zenoh:
                self.link = ZenohLink(self.config.zenoh, cfg.robot_id, self.desk.submit)
            driver.activate()
            self.state = Lifecycle.ACTIVE
            self._driver_notes(self.clock.now_ns())
            # The grid starts once the devices are up: a slow start-up is not an overrun.
            loop = ControlLoop(self.clock, cfg.period_ns, notifier=self.notifier)
            self._loop = loop
            self._deadlines = loop.deadlines
            start_ns = next_status_ns = self.clock.now_ns()
            self._event(start_ns, "start", f"driver {self.config.driver}, goal {self.goal}")
            if self._stop_early:
                loop.request_stop()
            end = loop.run(
                step,
                after=after,
                duration_s=duration_s,
                timeout_s=cfg.timeout_s if self.virtual else None,
            )
        finally:
            self._shutdown()
        if end.timed_out and tally.outcome is None:
            tally.outcome = Outcome.TIMEOUT
        assert end is not None
        assert loop is not None
        tick = end.ticks
        end_stamp = end.end_ns
        deadlines = loop.deadlines
        if tally.outcome is None:
            tally.outcome = Outcome.INTERRUPTED
        wall_s = (time.perf_counter_ns() - wall_start) / 1e9
        pose_xy = tally.last_xy or (math.nan, math.nan)
        options = self.config.driver_options
        world = driver.world_geometry()
        return RunResult(
            outcome=tally.outcome,
            reached=tally.reach_time_ns is not None,
            time_s=(end_stamp - start_ns) / 1e9,
            reach_time_s=None
            if tally.reach_time_ns is None
            else (tally.reach_time_ns - start_ns) / 1e9,
            ticks=tick,
            path_length_m=tally.path_length_m,
            min_clearance_m=tally.min_clearance_m,
            final_x_m=pose_xy[0],
            final_y_m=pose_xy[1],
            overruns=deadlines.overruns,
            skipped_ticks=deadlines.skipped,
            dropped_records=0 if self.recorder is None else self.recorder.dropped,
            wall_time_s=wall_s,
            ticks_per_s=tick / wall_s if wall_s > 0 else 0.0,
            loop=self.stats.summary(),
            fault=tally.fault,
            arena=None if world is None else world.name,
            seed=getattr(options, "seed", None),
        )

    def _apply_commands(self, now_ns: int) -> None:
        # The e-stop first: latched by the caller on Zenoh's thread, applied before anything
        # queued (a reset queued before it is outranked, see _reset).
        if self.desk.estop_latched and not self.estop:
            self.estop = True
            self._write(self.safety.stop())
            self._event(now_ns, "estop", "emergency stop latched until cmd/reset")
        for command in self.desk.drain():
            self._apply(command, now_ns)

    def _apply(self, command: Command, now_ns: int) -> None:
        kind = command.kind
        if kind is CommandKind.RESET:
            self._answer(command, now_ns, self._reset(command, now_ns))
        elif kind is CommandKind.STOP:
            self.paused = True
            self._event(now_ns, "stop", "stopping on request")
        elif kind is CommandKind.RESUME:
            refusal = None
            if self.estop:
                refusal = "e-stop is latched: send cmd/reset first"
            elif self.state is Lifecycle.FAULT:
                refusal = f"faulted ({self._tally.fault}): send cmd/reset first"
            else:
                self.paused = False
                self._event(now_ns, "resume", "moving again")
            self._answer(command, now_ns, refusal)
        elif kind is CommandKind.GOAL and command.goal is not None:
            self.goal = command.goal
            self.controller.reset()
            self.paused = False
            tally = self._tally
            tally.reach_time_ns = None
            if tally.outcome is Outcome.REACHED:
                tally.outcome = None
            self._event(now_ns, "goal", f"new goal {command.goal}")
        elif kind is CommandKind.SET_PARAMS:
            changes: dict[str, Any] = dict(command.params)
            self.controller.params = dataclasses.replace(self.controller.params, **changes)
            self._event(now_ns, "params", ", ".join(f"{k}={v}" for k, v in command.params))

    def _answer(self, command: Command, now_ns: int, refusal: str | None) -> None:
        """Answer a command the loop applied: ok, or refused with the reason (an event too)."""
        name = f"cmd/{command.kind.value}"
        if refusal is not None:
            self._event(now_ns, "refused", f"{name}: {refusal}")
        if command.reply is not None:
            if refusal is None:
                command.reply(True, {"ok": True, "command": name, "lifecycle": self.state.value})
            else:
                command.reply(False, error_message(name, refusal))

    def _reset(self, command: Command, now_ns: int) -> str | None:
        """Clear the e-stop latch and a fault, restarting a faulted driver; the robot stays
        stopped. Returns why not, if it could not: then the latch and the fault stay (the fault
        naming the failed restart)."""
        if command.estops != self.desk.estops:
            return "an e-stop latched after this reset was sent: send cmd/reset again"
        if self.driver.state is DriverState.FAULT:
            failure = self._restart_driver(now_ns)
            if failure is not None:
                return failure
        if not self.desk.release_estop(command.estops):
            return "an e-stop latched during the reset: send cmd/reset again"
        self.estop = False
        self.paused = True
        if self.state is Lifecycle.FAULT:
            self.state = Lifecycle.ACTIVE
            self._tally.fault = None
        self._event(now_ns, "reset", "latches cleared; stopped until cmd/resume")
        return None

    def _restart_driver(self, now_ns: int) -> str | None:
        """Bring a faulted driver back while the robot stays stopped: its own ``reset()`` (the
        device's start-up again) where it has one, else a fresh instance of the same class,
        configured and activated again. Returns why it failed, if it did.

        The loop waits for it: nothing is commanded meanwhile, and the overrun is counted.
        """
        driver = self.driver
        try:
            if driver.can_reset:
                driver.reset()
            else:
                with contextlib.suppress(DriverError):
                    driver.close()
                driver = type(driver)(  # type: ignore[call-arg]
                    self.config.driver_options, self.config.robot
                )
                self.driver = driver
                driver.configure()
            driver.activate()
        except DriverError as exc:
            failure = f"driver {self.config.driver}: restart failed: {exc}"
            self._tally.fault = failure
            self._event(now_ns, "reset_failed", failure)
            return failure
        self.safety.stop()
        self.controller.reset()
        self._event(now_ns, "driver_restarted", f"driver {self.config.driver} configured again")
        return None

    def _tick(self, tick: int, now_ns: int, period_ns: int, overruns: int, work_start: int) -> None:
        assert self.goal is not None
        goal = self.goal
        period_s = period_ns / 1e9
        try:
            observation: PlanarObservation = self.driver.read(now_ns)
        except DriverError as exc:
            self._fault(now_ns, f"driver {self.config.driver}: {exc}")
            self._record_fault_tick(tick, now_ns, period_ns, work_start)
            return
        lost = self.driver.authority_lost()
        if lost is not None:
            # Someone else commands the device: zero now, and only cmd/reset + cmd/resume move it.
            self._fault(now_ns, f"driver {self.config.driver}: {lost}")
        self._driver_notes(now_ns)
        out = self.controller.update(observation, goal, now_ns, period_s)
        # One pass through the filter per tick: a stop ramps down within the limits.
        wanted = VelocityCommand.zero() if self.paused else out.command
        verdict = self.safety.filter(wanted, observation, now_ns, period_s)
        if verdict.fault is not None:
            self._fault(now_ns, verdict.fault)
        if observation.collided:
            command = self.safety.stop()
            self._set_outcome(now_ns, Outcome.COLLISION, "collision with an obstacle")
            mode = Mode.COLLIDED
        elif self.estop:
            command, mode = self.safety.stop(), Mode.ESTOP
        elif self.state is Lifecycle.FAULT:
            command, mode = self.safety.stop(), Mode.FAULT
        elif self.paused:
            command, mode = verdict.command, Mode.STOPPED
        else:
            command, mode = verdict.command, _CONTROLLER_MODE[out.mode]
        self._write(command)
        self._account(tick, now_ns, observation, out, mode, command)
        compute_ns = time.perf_counter_ns() - work_start
        self.stats.add(period_ns, compute_ns)
        record = TickRecord(
            tick=tick,
            stamp_ns=now_ns + self.clock.log_offset_ns,
            pose=observation.pose,
            scan=observation.scan,
            goal=goal,
            activation=out.activation.copy(),
            stimulus=out.stimulus.copy(),
            selected_index=out.selected_index,
            selected_rad=None if out.selected_index < 0 else out.selected_rad,
            peak_activation=out.peak_activation,
            speed_factor=out.speed_factor,
            mode=mode,
            command=command,
            controller_command=out.command,
            distance_to_goal_m=out.distance_to_goal_m,
            pose_age_ns=now_ns - observation.pose_stamp_ns,
            scan_age_ns=now_ns - observation.scan.stamp_ns,
            period_ns=period_ns,
            compute_ns=compute_ns,
            overruns=overruns,
            lifecycle=self.state,
            fault=self._tally.fault if not self.estop else "e-stop latched",
        )
        self._last = record
        if self.recorder is None and self.log_path is not None:
            try:
                self.recorder = self._open_recorder(observation, goal, now_ns)
            except LogError as exc:
                self._log_failed(exc)
        self._to_log(lambda recorder: recorder.record(record))
        if self.link is not None:
            self.link.offer(record)

    def _record_fault_tick(self, tick: int, now_ns: int, period_ns: int, work_start: int) -> None:
        """No observation this tick: publish and log the fault with the last known pose and the
        zero command the driver is held at (a faulted driver takes no commands)."""
        last = self._last
        if last is None:
            return
        compute_ns = time.perf_counter_ns() - work_start
        self.stats.add(period_ns, compute_ns)
        record = dataclasses.replace(
            last,
            tick=tick,
            stamp_ns=now_ns + self.clock.log_offset_ns,
            mode=Mode.FAULT,
            command=VelocityCommand.zero(),
            controller_command=VelocityCommand.zero(),
            observed=False,
            period_ns=period_ns,
            compute_ns=compute_ns,
            lifecycle=self.state,
            fault=self._tally.fault,
        )
        self._last = record
        self._to_log(lambda recorder: recorder.record(record))
        if self.link is not None:
            self.link.offer(record)

    def _share(self, now_ns: int) -> None:
        """Status for queries, diagnostics for Zenoh: cheap, off the network. Without Zenoh
        nobody can ask, so nothing is built."""
        if self.link is None:
            return
        last = self._last
        status: Message = {
            "robot_id": self.config.service.robot_id,
            "lifecycle": self.state.value,
            "mode": self._tally.mode.value,
            "fault": self._tally.fault,
            "estop_latched": self.estop,
            "paused": self.paused,
        }
        if last is not None:
            status.update(
                stamp_ns=last.stamp_ns,
                pose={"x_m": last.pose.x_m, "y_m": last.pose.y_m, "yaw_rad": last.pose.yaw_rad},
                goal={
                    "x_m": last.goal.x_m,
                    "y_m": last.goal.y_m,
                    "tolerance_m": last.goal.tolerance_m,
                },
                distance_to_goal_m=last.distance_to_goal_m,
                peak_activation=last.peak_activation,
                command={
                    "linear_mps": last.command.linear_mps,
                    "angular_radps": last.command.angular_radps,
                },
            )
        self.desk.update(status, self.controller.params)
        if now_ns >= self._next_diagnostics_ns:
            # Period statistics sort thousands of samples: build them at the publish rate only.
            self._next_diagnostics_ns = now_ns + round(1e9 / self.config.zenoh.diagnostics_hz)
            self.link.offer_diagnostics(self.diagnostics(now_ns))

    def diagnostics(self, now_ns: int) -> Message:
        """Loop health, driver state and dropped messages (``nfdrive.Diagnostics``)."""
        deadlines = self._deadlines
        return {
            "stamp_ns": now_ns + self.clock.log_offset_ns,
            "robot_id": self.config.service.robot_id,
            "lifecycle": self.state.value,
            "fault": self._tally.fault,
            "loop": self.stats.summary(),
            "rate_hz": self.config.service.rate_hz,
            "overruns": 0 if deadlines is None else deadlines.overruns,
            "skipped_ticks": 0 if deadlines is None else deadlines.skipped,
            "driver": {
                "name": self.config.driver,
                "state": self.driver.state.value,
                "counters": self.driver.diagnostics(),
            },
            "log_error": self.log_error,
            "dropped": {
                "log": 0 if self.recorder is None else self.recorder.dropped,
                "zenoh": 0 if self.link is None else self.link.dropped,
            },
        }

    def _driver_notes(self, now_ns: int, *, final: bool = False) -> None:
        """The driver's warnings as events, and its counters as an event when they changed (at
        most once a second, and once more at the end), so that the log holds them."""
        for text in self.driver.take_warnings():
            self._event(now_ns, "driver_warning", text)
        if not final and now_ns < self._next_counters_ns:
            return
        self._next_counters_ns = now_ns + 1_000_000_000
        counters = self.driver.diagnostics()
        if counters and counters != self._counters:
            self._counters = counters
            self._event(now_ns, "driver_counters", json.dumps(counters, sort_keys=True))

    def _account(
        self,
        tick: int,
        now_ns: int,
        obs: PlanarObservation,
        out: PlanarOutput,
        mode: Mode,
        command: VelocityCommand,
    ) -> None:
        tally = self._tally
        xy = (obs.pose.x_m, obs.pose.y_m)
        if tally.last_xy is not None:
            tally.path_length_m += math.hypot(xy[0] - tally.last_xy[0], xy[1] - tally.last_xy[1])
        tally.last_xy = xy
        ranges = obs.scan.ranges_m
        if ranges.size:
            nearest = float(np.min(ranges))
            if math.isfinite(nearest):
                tally.min_clearance_m = min(
                    tally.min_clearance_m, nearest - self.config.robot.radius_m
                )
        if mode is not tally.mode:
            if mode in (Mode.COLLAPSED, Mode.REACHED, Mode.MOVING):
                self._event(now_ns, mode.value, f"tick {tick}, peak {out.peak_activation:.3f}")
            tally.mode = mode
        if mode is Mode.REACHED and tally.reach_time_ns is None:
            tally.reach_time_ns = now_ns
            self._set_outcome(now_ns, Outcome.REACHED, f"goal reached at tick {tick}")
        standing = abs(command.linear_mps) < 1e-6 and abs(command.angular_radps) < 1e-6
        if mode is Mode.COLLAPSED and standing:
            if tally.stalled_since_ns is None:
                tally.stalled_since_ns = now_ns
            elif self.virtual and (
                now_ns - tally.stalled_since_ns >= self.config.service.stall_timeout_s * 1e9
            ):
                self._set_outcome(now_ns, Outcome.STOPPED, "no free direction: peak collapsed")
        else:
            tally.stalled_since_ns = None

    # -- helpers ------------------------------------------------------------------------------
    def status(self, tick: int, elapsed_ns: int) -> Status:
        """The current state for a status line."""
        last = self._last
        pose = last.pose if last is not None else None
        return Status(
            tick=tick,
            time_s=elapsed_ns / 1e9,
            x_m=math.nan if pose is None else pose.x_m,
            y_m=math.nan if pose is None else pose.y_m,
            yaw_rad=math.nan if pose is None else pose.yaw_rad,
            distance_to_goal_m=math.nan if last is None else last.distance_to_goal_m,
            linear_mps=0.0 if last is None else last.command.linear_mps,
            angular_radps=0.0 if last is None else last.command.angular_radps,
            peak_activation=math.nan if last is None else last.peak_activation,
            mode=self._tally.mode,
            state=self.state,
            overruns=0 if last is None else last.overruns,
            period_p99_ms=self.stats.summary()["period_p99_ms"],
            dropped=0 if self.recorder is None else self.recorder.dropped,
            fault=self._tally.fault,
        )

    def _default_workspace(self, goal: Goal2D) -> Workspace | None:
        """Without ``[workspace]``: the known world's extent (and start and goal) plus a margin
        of a tenth of its size; with no known world, goals are not bounded."""
        world = self.driver.world_geometry()
        if world is None:
            return None
        xs = [world.start.x_m, goal.x_m]
        ys = [world.start.y_m, goal.y_m]
        if world.circles.size:
            xs += [
                float(np.min(world.circles[:, 0] - world.circles[:, 2])),
                float(np.max(world.circles[:, 0] + world.circles[:, 2])),
            ]
            ys += [
                float(np.min(world.circles[:, 1] - world.circles[:, 2])),
                float(np.max(world.circles[:, 1] + world.circles[:, 2])),
            ]
        for points in (*world.polygons, world.segments.reshape(-1, 2)):
            if points.size:
                xs += [float(np.min(points[:, 0])), float(np.max(points[:, 0]))]
                ys += [float(np.min(points[:, 1])), float(np.max(points[:, 1]))]
        margin = 0.1 * max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
        return Workspace(min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin)

    def _initial_goal(self) -> Goal2D:
        goal = self.config.goal or self.driver.suggested_goal()
        if goal is None:
            raise self._missing_goal()
        return goal

    def _on_fault(self) -> None:
        self._tally.mode = Mode.FAULT

    def _event(self, now_ns: int, kind: str, detail: str) -> None:
        record = EventRecord(now_ns + self.clock.log_offset_ns, kind, detail)
        if self.recorder is not None:
            self._to_log(lambda recorder: recorder.event(record))
        elif self.log_path is not None:
            self._tally.events.append(record)
        if self.link is not None:
            self.link.offer_event(record)
        if self.on_event is not None:
            self.on_event(record)

    def _to_log(self, put: Callable[[McapRecorder], None]) -> None:
        """Hand something to the recorder; a failed log (disk full) never stops the robot."""
        recorder = self.recorder
        if recorder is None:
            return
        try:
            put(recorder)
        except LogError as exc:
            self.recorder = None
            with contextlib.suppress(LogError):  # the failure being handled, reported below
                recorder.close()
            self._log_failed(exc)

    def _log_failed(self, exc: LogError) -> None:
        self.log_path = None  # do not reopen: the disk is not going to empty by itself
        self.log_error = str(exc)
        self._event(self.clock.now_ns(), "log_failed", f"recording stopped: {exc}")

    def _open_recorder(self, obs: PlanarObservation, goal: Goal2D, now_ns: int) -> McapRecorder:
        assert self.log_path is not None
        world = self.driver.world_geometry()
        header = RunHeader(
            robot_id=self.config.service.robot_id,
            rate_hz=self.config.service.rate_hz,
            clock=ClockKind.VIRTUAL if self.virtual else ClockKind.REALTIME,
            seed=getattr(self.config.driver_options, "seed", None),
            config_toml=self.config.text,
            effective_config=config_table(self.config),
            robot_radius_m=self.config.robot.radius_m,
            range_max_m=obs.scan.range_max_m,
            range_min_m=obs.scan.range_min_m,
            directions_rad=self.controller.directions_rad.copy(),
            arena=world
            if world is not None
            else WorldGeometry("unknown", np.zeros((0, 3)), (), np.zeros((0, 4)), obs.pose, goal),
            start_stamp_ns=now_ns + self.clock.log_offset_ns,
        )
        recorder = McapRecorder(
            self.log_path,
            PlanarLayout(header),
            block_when_full=self.virtual,
            queue_size=self.config.log.queue_size,
        )
        for event in self._tally.events:
            recorder.event(event)
        self._tally.events.clear()
        return recorder

    def _shutdown(self) -> None:
        """Zero command, driver closed, log and Zenoh closed: on every exit path."""
        if self.notifier is not None:
            self.notifier.notify("STOPPING=1")
        try:
            if self.driver.state is DriverState.ACTIVE:
                self._write(self.safety.stop())
                last = self._last
                moving = last is not None and (
                    last.command.linear_mps != 0.0 or last.command.angular_radps != 0.0
                )
                if moving and last is not None and self.recorder is not None:
                    # The stop is a command sent like any other: the log shows it, as the
                    # shutdown's (lifecycle STOPPED: no tick of the controller).
                    stop = dataclasses.replace(
                        last,
                        tick=last.tick + 1,
                        stamp_ns=self.clock.now_ns() + self.clock.log_offset_ns,
                        mode=Mode.STOPPED,
                        command=VelocityCommand.zero(),
                        lifecycle=Lifecycle.STOPPED,
                    )
                    self._to_log(lambda recorder: recorder.record(stop))
            self._driver_notes(self.clock.now_ns(), final=True)
            self._event(self.clock.now_ns(), "shutdown", "")
        finally:
            try:
                self.driver.close()
            finally:
                if self.state is not Lifecycle.FAULT:
                    self.state = Lifecycle.STOPPED
                self.desk.close()  # what is still waiting is refused, before the link goes
                try:
                    if self.link is not None:
                        self.link.close()
                finally:
                    if self.recorder is not None:
                        try:
                            self.recorder.close()
                        except LogError as exc:
                            self.log_error = str(exc)
                            if self.on_event is not None:
                                self.on_event(EventRecord(0, "log_failed", str(exc)))
