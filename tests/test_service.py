"""The service loop as a robot would experience it: boxed in it stops, stale data stops it."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from nfdrive.drivers import DriverState, available_drivers, load_driver
from nfdrive.errors import (
    ConfigError,
    DriverInitializationError,
    DriverOperationError,
    DriverStateError,
)
from nfdrive.interfaces import PlanarObservation, Pose2D, RangeScan, RobotSpec, VelocityCommand
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.mcap_read import read_log
from nfdrive.io.messages import Lifecycle
from nfdrive.io.planar.log import LogData
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.runtime.clock import MonotonicClock, VirtualClock
from nfdrive.runtime.config import load_config, with_driver_options
from nfdrive.runtime.safety import SafetyFilter
from nfdrive.runtime.service import Outcome, RunResult, Service
from nfdrive.sim.driver import SimPlanarDriver

REPO = Path(__file__).resolve().parents[1]
INDOOR = REPO / "configs" / "indoor.toml"

BOXED = """
name = "boxed"
[start]
x_m = 0.0
y_m = 0.0
yaw_rad = 0.0
[goal]
x_m = 6.0
y_m = 0.0
tolerance_m = 0.3
"""


def boxed_arena(tmp_path: Path) -> Path:
    """A ring of discs around the start, touching each other: no way out."""
    text = BOXED
    for k in range(24):
        angle = 2 * math.pi * k / 24
        text += (
            f"[[circle]]\nx_m = {1.2 * math.cos(angle):.4f}\ny_m = {1.2 * math.sin(angle):.4f}\n"
            "radius_m = 0.2\n"
        )
    path = tmp_path / "boxed.toml"
    path.write_text(text)
    return path


def indoor(arena: Path) -> PlanarConfig:
    return with_driver_options(load_config(INDOOR), arena=arena)


def test_boxed_in_robot_stops_without_touching_anything(tmp_path: Path) -> None:
    log = tmp_path / "boxed.mcap"
    config = indoor(boxed_arena(tmp_path))
    result = Service(config, VirtualClock(), log_path=log).run()
    assert result.outcome is Outcome.STOPPED
    assert math.hypot(result.final_x_m, result.final_y_m) < 0.5
    data = read_log(log, LogData)
    assert "collapsed" in {str(m) for m in data.mode}
    assert "collided" not in {str(m) for m in data.mode}
    assert data.linear_mps[-1] == 0.0


class StaleScanDriver(SimPlanarDriver):
    """The simulated base whose range sensor freezes after a while (a hung sensor thread)."""

    freeze_after_ns = 2_000_000_000

    def _read(self, now_ns: int) -> PlanarObservation:
        obs = super()._read(now_ns)
        if now_ns < self.freeze_after_ns:
            self._frozen = obs.scan
            self.frozen_stamp_ns = obs.scan.stamp_ns
            return obs
        return dataclasses.replace(obs, scan=self._frozen)


def test_stale_scan_gives_zero_command_within_one_tick_and_a_fault(tmp_path: Path) -> None:
    config = indoor(REPO / "configs" / "arenas" / "clutter.toml")
    driver = StaleScanDriver(config.driver_options, config.robot)
    log = tmp_path / "stale.mcap"
    result = Service(config, VirtualClock(), log_path=log, driver=driver).run()
    assert result.outcome is Outcome.FAULT
    assert result.fault is not None
    assert "stale scan" in result.fault
    data = read_log(log, LogData)
    limit_ns = round(config.service.max_observation_age_s * 1e9)
    frozen_ns = driver.frozen_stamp_ns
    faults = [i for i, m in enumerate(data.mode) if str(m) == "fault"]
    assert faults, "no fault tick recorded"
    first = faults[0]
    # The first tick whose scan is too old already sends zero; the tick before was fine.
    assert data.stamp_ns[first] - frozen_ns > limit_ns
    assert data.stamp_ns[first - 1] - frozen_ns <= limit_ns
    assert data.linear_mps[first] == 0.0
    assert data.angular_radps[first] == 0.0
    assert data.linear_mps[first - 1] > 0.0
    assert any("stale scan" in e.detail for e in data.events)


def test_safety_filter_enforces_limits_after_the_controller() -> None:
    robot = RobotSpec(0.3, 1.0, 2.0, 1.0, 4.0)
    safety = SafetyFilter(robot, max_observation_age_ns=100_000_000)
    scan = RangeScan(0, np.zeros(1), np.full(1, np.inf), 5.0)
    obs = PlanarObservation(0, Pose2D(0.0, 0.0, 0.0), 0, scan)
    verdict = safety.filter(VelocityCommand(50.0, -50.0), obs, 10_000_000, 0.02)
    assert verdict.fault is None
    assert verdict.command.linear_mps == pytest.approx(0.02)  # accel 1 m/s^2 for 20 ms
    assert verdict.command.angular_radps == pytest.approx(-0.08)
    bad = safety.filter(VelocityCommand(math.nan, 0.0), obs, 10_000_000, 0.02)
    assert bad.command == VelocityCommand.zero()
    assert bad.fault is not None


def test_driver_lifecycle_gates_commands(tmp_path: Path) -> None:
    config = indoor(REPO / "configs" / "arenas" / "gap.toml")
    driver = SimPlanarDriver(config.driver_options, config.robot)
    with pytest.raises(DriverStateError, match="only while active"):
        driver.write(VelocityCommand(0.1, 0.0))
    driver.configure()
    driver.activate()
    driver.write(VelocityCommand(0.1, 0.0))
    driver.close()
    driver.close()  # idempotent
    assert driver.state is DriverState.CLOSED
    with pytest.raises(DriverStateError):
        driver.write(VelocityCommand(0.1, 0.0))


def test_registry_names_the_unknown_driver() -> None:
    assert "sim" in available_drivers()
    assert load_driver("sim") is SimPlanarDriver
    with pytest.raises(DriverInitializationError, match=r"unknown driver 'warp'.*sim"):
        load_driver("warp")


def test_a_full_disk_stops_the_log_not_the_robot(tmp_path: Path) -> None:
    """/dev/full accepts the open and fails every write with ENOSPC."""
    events: list[str] = []
    config = indoor(REPO / "configs" / "arenas" / "gap.toml")
    service = Service(
        config, VirtualClock(), log_path=Path("/dev/full"), on_event=lambda e: events.append(e.kind)
    )
    result = service.run()
    assert result.outcome is Outcome.REACHED
    assert service.telemetry.log_error is not None
    assert "log_failed" in events


@pytest.mark.parametrize("clock", [VirtualClock, MonotonicClock])
def test_the_log_is_written_on_the_loops_thread_on_the_virtual_clock_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, clock: type[VirtualClock | MonotonicClock]
) -> None:
    """In real time the recorder's writer thread keeps the disk off the loop; on the virtual
    clock, which keeps no period, the loop writes (no GIL hand-offs); every tick is logged."""
    writers: list[str] = []
    write_tick = McapRecorder._write_tick

    def spy(recorder: McapRecorder, tick: object) -> None:
        writers.append(threading.current_thread().name)
        write_tick(recorder, tick)

    monkeypatch.setattr(McapRecorder, "_write_tick", spy)
    log = tmp_path / "run.mcap"
    config = indoor(REPO / "configs" / "arenas" / "gap.toml")
    result = Service(config, clock(), log_path=log).run(0.5, hold_at_goal=False)
    loop = threading.current_thread().name
    if clock is VirtualClock:
        assert set(writers) == {loop}
    else:
        assert writers
        assert all(name.startswith("mcap-writer") for name in writers)
    # Every tick, and the stop written at shutdown.
    assert read_log(log, LogData).ticks == len(writers) == result.ticks + 1


class FlakyDriver(SimPlanarDriver):
    """Fails once, after a second of driving, like a drive dropping off the bus."""

    failed_once = False

    def _read(self, now_ns: int) -> PlanarObservation:
        if not FlakyDriver.failed_once and self._reads > 50:
            FlakyDriver.failed_once = True
            raise DriverOperationError("drive 2: heartbeat lost")
        self._reads += 1
        return super()._read(now_ns)

    _reads = 0


def lifecycle(service: Service) -> Lifecycle:
    """The service's state, read through a call so that mypy does not narrow it."""
    return service.state


def test_reset_restarts_a_faulted_driver_and_resume_moves_on() -> None:
    config = indoor(REPO / "configs" / "arenas" / "target_behind_obstacle.toml")
    FlakyDriver.failed_once = False
    service = Service(
        config, MonotonicClock(), driver=FlakyDriver(config.driver_options, config.robot)
    )
    results: list[object] = []
    runner = threading.Thread(target=lambda: results.append(service.run(30.0, hold_at_goal=False)))
    runner.start()
    try:
        deadline = time.monotonic() + 10.0
        while service.state is not Lifecycle.FAULT and time.monotonic() < deadline:
            time.sleep(0.05)
        assert service.state is Lifecycle.FAULT
        assert service._tally.fault is not None
        assert "heartbeat lost" in service._tally.fault
        time.sleep(0.3)
        assert service.last is not None
        assert service.last.command == VelocityCommand.zero()  # stopped while faulted
        ok, reply = service.desk.handle("cmd/reset", None)
        assert ok, reply
        time.sleep(0.5)
        assert lifecycle(service) is Lifecycle.ACTIVE
        assert service.last.mode.value == "stopped"  # no motion before resume
        ok, reply = service.desk.handle("cmd/resume", None)
        assert ok, reply
    finally:
        runner.join(timeout=40.0)
    result = results[0]
    assert isinstance(result, RunResult)
    assert result.outcome is Outcome.REACHED


@pytest.mark.parametrize("side_m", [3.0, -2.0, 6.0])
def test_a_goal_beside_the_moving_robot_inside_its_turning_circle_is_reached(
    side_m: float,
) -> None:
    """The default robot (5 m/s, 1.5 rad/s: a tightest turn of 3.3 m radius at full speed)
    gets a new goal beside it while it drives at full speed, as ``nfdrive goal`` gives one.
    The paper's speed law alone kept it circling the goal for ever (the field's peak trails
    the sweeping goal bearing and asks for exactly the orbit's turn); slowing down until the
    tightest turn passes through the goal brings it in."""
    config = load_config(REPO / "configs" / "default.toml")
    robot = config.robot
    # The bound: brake from top speed (v / a), turn the heading once all the way round
    # (2 pi / w_max), and drive a full turning circle's circumference at top speed
    # (2 pi v / w_max, over v): one more lap than the loop the robot needs to come round.
    brake_s = robot.max_linear_mps / robot.max_linear_accel_mps2
    bound_s = brake_s + 2.0 * (2.0 * math.pi / robot.max_angular_radps)
    sent: list[float] = []

    def on_status(status: object) -> None:
        del status
        record = service.last
        # Once at full speed (the cruise speed times the peak's factor, 0.9 and more here).
        if sent or record.command.linear_mps < 0.9 * robot.max_linear_mps:
            return
        pose = record.pose
        x = pose.x_m - side_m * math.sin(pose.yaw_rad)
        y = pose.y_m + side_m * math.cos(pose.yaw_rad)
        sent.append(record.tick * config.service.period_ns / 1e9)
        payload = f'{{"x_m": {x}, "y_m": {y}, "tolerance_m": 1.0}}'.encode()
        service.desk.submit("cmd/goal", payload, lambda ok, message: None)

    service_cfg = dataclasses.replace(config.service, status_period_s=0.1, timeout_s=60.0)
    config = dataclasses.replace(config, service=service_cfg)
    service = Service(config, VirtualClock(), on_status=on_status)
    result = service.run()
    assert sent, "never at full speed"
    assert result.outcome is Outcome.REACHED, result
    assert result.reach_time_s is not None
    assert result.reach_time_s - sent[0] < bound_s, (result.reach_time_s - sent[0], bound_s)


class GoallessSimDriver(SimPlanarDriver):
    """The simulated robot in its arena, bringing no goal: as a hardware driver brings none."""

    def suggested_goal(self) -> None:
        return None


def test_no_goal_on_the_virtual_clock_is_refused_naming_goal_unless_it_has_a_duration(
    tmp_path: Path,
) -> None:
    config = load_config(REPO / "configs" / "default.toml")
    assert config.goal is None
    driver = GoallessSimDriver(config.driver_options, config.robot)
    with pytest.raises(ConfigError, match=r"default\.toml: goal: missing key: on the virtual"):
        Service(config, VirtualClock(), driver=driver).run()
    assert driver.state is DriverState.CLOSED  # configured, then closed: nothing left open
    # With a duration it holds, idle, and the log says so tick by tick.
    log = tmp_path / "idle.mcap"
    driver = GoallessSimDriver(config.driver_options, config.robot)
    result = Service(config, VirtualClock(), driver=driver, log_path=log).run(duration_s=2.0)
    assert result.outcome is Outcome.INTERRUPTED, result
    assert result.path_length_m == 0.0
    data = read_log(log, LogData)
    ticks = len(data.mode)
    assert ticks >= round(2.0 * config.service.rate_hz)
    assert {str(m) for m in data.mode} == {"idle"}
    assert not np.any(data.linear_mps)
    assert not np.any(data.angular_radps)
    idle = [e for e in data.events if e.kind == "idle"]
    assert [e.detail for e in idle] == ["waiting for a goal on nfdrive/r1/cmd/goal"]
