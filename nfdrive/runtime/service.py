"""The service: one loop for every robot kind (ros2_control's controller manager).

One tick, in this order, owned by the loop::

    driver.read(now)                      -> observation
    kind.update(obs, goal, now, dt)       -> the controller's output  (stimulus -> field -> readout)
    kind.gate(out, obs, now, dt)          -> command                  (stale data, limits)
    driver.write(command)                 (the driver's own gate: finite, within the limits)
    telemetry.tick(record)                -> log queue and Zenoh publisher, off this thread

What differs between a mobile base and an arm is the robot kind's (:mod:`nfdrive.runtime.kind`);
where the results go is the telemetry's (:mod:`nfdrive.runtime.telemetry`). The loop runs on
absolute deadlines on a :class:`MonotonicClock`, counting overruns, or on a
:class:`VirtualClock` as fast as the CPU goes, deterministic for a seed.

Lifecycle: UNCONFIGURED -> INACTIVE (driver configured) -> ACTIVE (commanding) -> STOPPED at
the end; FAULT when a driver fails or data goes stale: the kind's stop command at once, and
from then on. Recovery is explicit and never moves the robot by itself: ``cmd/reset`` clears
the fault (and the e-stop latch), starting a faulted driver again, and leaves the robot stopped;
it is answered once that has been tried. ``cmd/resume`` (or a new goal) moves it; a resume while
latched or faulted is refused with the reason. A fault whose cause persists (data still stale)
comes back on the next tick. The e-stop is latched by the desk on the caller's thread and
applied at the start of the next tick, before any queued command. Without a goal (no ``[goal]``
and none from the driver: hardware) it starts idle: ACTIVE, mode ``idle``, the kind's stop
command each tick until ``cmd/goal`` (``cmd/resume`` refused); on the virtual clock only with a
duration (else ConfigError naming ``goal``). A simulated arena's own goal is used as before.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from nfdrive.drivers import Driver, DriverState
from nfdrive.errors import ConfigError, DriverError
from nfdrive.io.messages import EventRecord, Lifecycle
from nfdrive.io.zenoh_link import error_message
from nfdrive.kinds import create_driver, kind_for_config, restart_driver
from nfdrive.runtime.clock import Clock, VirtualClock
from nfdrive.runtime.commands import Command, CommandDesk, CommandKind
from nfdrive.runtime.config import Config
from nfdrive.runtime.kind import AnyKind, Controller, ServiceMode
from nfdrive.runtime.loop import ControlLoop, LoopEnd
from nfdrive.runtime.result import Outcome, RunResult, RunTally
from nfdrive.runtime.sdnotify import SystemdNotifier
from nfdrive.runtime.telemetry import Status, Telemetry
from nfdrive.runtime.timing import Deadlines

__all__ = ["Outcome", "RunResult", "Service", "Status", "create_driver"]


class Service:
    """Runs the loop; ``request_stop`` (signal-safe) ends it cleanly: the stop command, the
    driver closed, the log closed. ``controller`` replaces the kind's own (benchmarks)."""

    def __init__(
        self,
        config: Config,
        clock: Clock,
        *,
        log_path: Path | None = None,
        on_status: Callable[[Status], None] | None = None,
        on_event: Callable[[EventRecord], None] | None = None,
        driver: Driver[Any, Any] | None = None,
        controller: Controller | None = None,
        zenoh: bool = False,
        notifier: SystemdNotifier | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.virtual = isinstance(clock, VirtualClock)
        self.telemetry = Telemetry(
            config, clock, virtual=self.virtual, log_path=log_path, on_event=on_event
        )
        self.on_status = on_status
        self.driver = driver if driver is not None else create_driver(config)
        self.kind: AnyKind = kind_for_config(config)(config, self.driver, controller)
        self.use_zenoh = zenoh and config.zenoh.enabled
        self.notifier = notifier
        self.desk = CommandDesk(self.kind.tunables(), self.controller.params)
        self.state = Lifecycle.UNCONFIGURED
        self.goal: Any = None
        self.paused = False
        self.estop = False
        #: The newest tick record and observation.
        self.last: Any = None
        self._observation: Any = None
        self._loop: ControlLoop | None = None
        self._stop_early = False
        stall_ns = config.service.stall_timeout_s * 1e9 if self.virtual else None
        self._tally = RunTally(self._event, stall_ns)

    @property
    def controller(self) -> Controller:
        """The controller the kind drives (its own, or the one passed in)."""
        return self.kind.controller

    @property
    def fault_reason(self) -> str | None:
        """Why the service is in fault, if it is."""
        return self._tally.fault

    @property
    def mode(self) -> str:
        """The service's mode now (the kind's, or the service's own: stopped, fault, ...)."""
        return str(self._tally.mode)

    @property
    def deadlines(self) -> Deadlines | None:
        """The loop's deadlines (None before the loop starts)."""
        return None if self._loop is None else self._loop.deadlines

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick (safe from a signal handler)."""
        self._stop_early = True
        if self._loop is not None:
            self._loop.request_stop()

    # -- the run -------------------------------------------------------------------------------
    def run(
        self, duration_s: float | None = None, *, hold_at_goal: bool | None = None
    ) -> RunResult:
        """Run until the outcome is decided (virtual clock), or until stopped (real time).

        ``hold_at_goal``: keep the loop running (the stop command) after the goal is reached,
        as the daemon does; default True in real time, False on the virtual clock.
        """
        hold = (not self.virtual) if hold_at_goal is None else hold_at_goal
        wall_start = time.perf_counter_ns()
        cfg = self.config.service
        tally = self._tally
        status_period_ns = round(cfg.status_period_s * 1e9)

        def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
            self._apply_commands(now_ns)
            self._tick(tick, now_ns, period_ns, work_start)
            outcome = tally.outcome
            return outcome is None or (outcome is Outcome.REACHED and hold)

        def after(ticks: int, now_ns: int) -> None:
            status = self.telemetry.share(now_ns, self)
            if status is not None:
                self.desk.update(status, self.controller.params, self.goal)
            if self.on_status is not None and now_ns >= next_status[0]:
                next_status[0] += status_period_ns
                self.on_status(self.telemetry.status_line(self, ticks, now_ns - start_ns))

        end: LoopEnd | None = None
        try:
            self.driver.configure()
            self.state = Lifecycle.INACTIVE
            self.goal = self.kind.initial_goal()
            if self.goal is None and self.virtual and duration_s is None:
                raise ConfigError(
                    f"{self.config.source}: goal: missing key: on the virtual clock a run without "
                    "a goal would wait for one forever (give [goal], or a duration to hold)"
                )
            self.desk.take_goals(self.kind.goals(self.goal), self.goal)
            if self.use_zenoh:
                self.telemetry.open_link(self.desk.submit, dict(self.kind.telemetry))
            if self.config.foxglove.listen is not None:
                self.telemetry.open_live(self.kind.layout_type)
            self.driver.activate()
            self.state = Lifecycle.ACTIVE
            self.telemetry.driver_notes(self.clock.now_ns(), self.driver)
            # The grid starts once the devices are up: a slow start-up is not an overrun.
            self._loop = ControlLoop(
                self.clock, cfg.period_ns, notifier=self.notifier, priority=cfg.realtime_priority
            )
            start_ns = self._loop.deadlines.next_ns - cfg.period_ns
            next_status = [start_ns]
            aim = "no goal: idle" if self.goal is None else f"goal {self.goal}"
            self._event(start_ns, "start", f"driver {self.config.driver}, {aim}")
            if self._stop_early:
                self._loop.request_stop()
            end = self._loop.run(
                step,
                after=after,
                duration_s=duration_s,
                timeout_s=cfg.timeout_s if self.virtual else None,
            )
        finally:
            self._shutdown()
        return self._result(end, wall_start)

    def _result(self, end: LoopEnd | None, wall_start: int) -> RunResult:
        assert end is not None
        assert self._loop is not None
        wall_s = (time.perf_counter_ns() - wall_start) / 1e9
        arena, seed = self.kind.arena_and_seed()
        return self._tally.result(
            end,
            self._loop.deadlines,
            wall_s,
            dropped_records=self.telemetry.dropped,
            loop=self.telemetry.stats.summary(),
            arena=arena,
            seed=seed,
        )

    # -- commands, between ticks -----------------------------------------------------------------
    def _apply_commands(self, now_ns: int) -> None:
        # The e-stop first: latched by the caller on Zenoh's thread, applied before anything
        # queued (a reset queued before it is outranked, see _reset).
        if self.desk.estop_latched and not self.estop:
            self.estop = True
            self._write(self.kind.stop(self._observation))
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
            elif self.goal is None:
                refusal = "idle: no goal to resume: send cmd/goal"
            else:
                self._move_on()
                self._event(now_ns, "resume", "moving again")
            self._answer(command, now_ns, refusal)
        elif kind is CommandKind.GOAL and command.goal is not None:
            self.goal = command.goal
            self.controller.reset()
            self._move_on()
            self._tally.new_goal()
            self._event(now_ns, "goal", f"new goal {command.goal}")
        elif kind is CommandKind.SET_PARAMS:
            changes: dict[str, Any] = dict(command.params)
            self.controller.params = dataclasses.replace(self.controller.params, **changes)
            self._event(now_ns, "params", ", ".join(f"{k}={v}" for k, v in command.params))

    def _move_on(self) -> None:
        if self.paused:
            self.kind.resumed()
        self.paused = False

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
        """Bring a faulted driver back while the robot stays stopped (:func:`restart_driver`).
        Returns why it failed, if it did.

        The loop waits for it: nothing is commanded meanwhile, and the overrun is counted.
        """
        name = self.config.driver
        try:
            self.driver = self.kind.driver = restart_driver(self.driver, self.config)
        except DriverError as exc:
            failure = f"driver {name}: restart failed: {exc}"
            self._tally.fault = failure
            self._event(now_ns, "reset_failed", failure)
            return failure
        self.kind.restarted()
        self._event(now_ns, "driver_restarted", f"driver {name} configured again")
        return None

    # -- one tick --------------------------------------------------------------------------------
    def _tick(self, tick: int, now_ns: int, period_ns: int, work_start: int) -> None:
        kind, goal, name = self.kind, self.goal, self.config.driver
        period_s = period_ns / 1e9
        try:
            observation = self.driver.read(now_ns)
        except DriverError as exc:
            self._fault(now_ns, f"driver {name}: {exc}")
            if self.last is not None:
                # The last known state, held (a faulted driver takes no commands).
                health = self.telemetry.health(self, period_ns, work_start)
                self._record(
                    kind.fault_record(self.last, tick, self.telemetry.stamp(now_ns), health)
                )
            return
        self._observation = observation
        lost = self.driver.authority_lost()
        if lost is not None:
            # Someone else commands the device: stop now; only cmd/reset + cmd/resume move it.
            self._fault(now_ns, f"driver {name}: {lost}")
        self.telemetry.driver_notes(now_ns, self.driver)
        idle, aim = goal is None, kind.aim(goal, observation)  # idle: no goal yet, held
        out = kind.update(observation, aim, now_ns, period_s)
        # One pass through the gate per tick: a stop ramps down within the limits.
        command, fault = kind.gate(out, observation, now_ns, period_s, self.paused or idle)
        if fault is not None:
            self._fault(now_ns, fault)
        mode: str
        if observation.collided:
            command, mode = kind.stop(observation), ServiceMode.COLLIDED
            self._tally.decide(now_ns, Outcome.COLLISION, kind.collision_detail)
        elif self.estop:
            command, mode = kind.stop(observation), ServiceMode.ESTOP
        elif self.state is Lifecycle.FAULT:
            command, mode = kind.stop(observation), ServiceMode.FAULT
        elif self.paused:
            mode = ServiceMode.STOPPED
        else:
            mode = ServiceMode.IDLE if idle else kind.mode(out)
        self._write(command)
        judged = kind.judge(tick, observation, out, mode, command)
        if mode is ServiceMode.IDLE:
            judged = dataclasses.replace(judged, mode_event=self.telemetry.waiting_for_goal)
        self._tally.account(now_ns, judged, mode)
        health = self.telemetry.health(self, period_ns, work_start)
        stamp = self.telemetry.stamp(now_ns)
        self._record(kind.record(tick, now_ns, stamp, observation, aim, out, mode, command, health))

    def _record(self, record: Any) -> None:
        self.last = record
        self.telemetry.tick(record, self.kind, self._observation, record.goal)

    def _write(self, command: Any) -> None:
        if command is None:
            return
        try:
            self.driver.write(command)
        except DriverError as exc:
            self._fault(self.clock.now_ns(), f"driver {self.config.driver}: {exc}")
        else:
            self.kind.sent(command)

    def _fault(self, now_ns: int, reason: str) -> None:
        if self.state is Lifecycle.FAULT:
            return
        self.state = Lifecycle.FAULT
        self._tally.fault = reason
        self._tally.mode = ServiceMode.FAULT
        self._event(now_ns, "fault", reason)
        if self.virtual:
            self._tally.decide(now_ns, Outcome.FAULT, reason)

    def _event(self, now_ns: int, kind: str, detail: str) -> None:
        self.telemetry.event(now_ns, kind, detail)

    # -- the end -------------------------------------------------------------------------------
    def _shutdown(self) -> None:
        """The stop command, the driver closed, the log and Zenoh closed: on every exit path."""
        if self.notifier is not None:
            self.notifier.notify("STOPPING=1")
        try:
            if self.driver.state is DriverState.ACTIVE:
                self._write(self.kind.stop(self._observation))
                if self.last is not None and self.telemetry.recorder is not None:
                    # The stop is sent like any command: the log shows it, lifecycle STOPPED
                    # (no tick of the controller: a replay leaves it out).
                    stamp = self.telemetry.stamp(self.clock.now_ns())
                    stop = self.kind.stop_record(self.last, self.last.tick + 1, stamp)
                    if stop is not None:
                        self.telemetry.log(dataclasses.replace(stop, lifecycle=Lifecycle.STOPPED))
                # The device's stop (a CAN stop waits for standstill) before the last notes:
                # what it warns about is in the run's events.
                self.driver.deactivate()
            self.telemetry.driver_notes(self.clock.now_ns(), self.driver, final=True)
            self._event(self.clock.now_ns(), "shutdown", "")
        finally:
            try:
                self.driver.close()
            finally:
                if self.state is not Lifecycle.FAULT:
                    self.state = Lifecycle.STOPPED
                self.desk.close()  # what is still waiting is refused, before the link goes
                self.telemetry.close()
