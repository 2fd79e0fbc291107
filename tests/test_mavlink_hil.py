"""Hardware in the loop: the daemon's service and MavlinkDriver against the emulated autopilot
(``python -m nfdrive.sim.emulators.autopilot``) in another process, over UDP on 127.0.0.1.

The arena-crossing tests run the robot at 15 units/s (the shipped configs: 5) to stay well under
a minute; the arena is the paper's, unchanged. The emulator follows ArduPilot's and PX4's rules
(see ``sim/emulators/autopilot.py``); the tests of each rule and of each defect of issue 12 are in
``tests/test_mavlink_rules.py``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from nfdrive.drivers import DriverState
from nfdrive.drivers.mavlink import AutopilotKind, MavlinkDriver, RangeMessages
from nfdrive.drivers.mavlink.protocol import MavAutopilot
from nfdrive.errors import DriverInitializationError, DriverTimeoutError
from nfdrive.interfaces import VelocityCommand
from nfdrive.runtime.clock import MonotonicClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service, create_driver

from .mavlink_helpers import (
    PROXIMITY_CONFIG,
    ROVER_CONFIG,
    ServiceThread,
    autopilot,
    free_udp_port,
    rover_config,
    settled,
    wait_for_motion,
)


# -- the tests ---------------------------------------------------------------------------------
def test_daemon_drives_the_emulated_rover_across_the_paper_arena() -> None:
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port, "--guided-timeout", "3.0") as ap:
        run = ServiceThread(config, duration_s=55.0)
        t0 = time.monotonic()
        run.start()
        run.event("outcome_reached", timeout_s=55.0)
        elapsed_s = time.monotonic() - t0
        result = run.stop()
        stats = run.driver.stats
        status = ap.wait_for("the rover to stop", lambda s: s["speed_mps"] == 0.0, 5.0)
    assert result.reached, result
    assert not status["collided"]
    assert status["mode"] == "GUIDED"
    assert status["armed"]
    # The autopilot's own pose is at the goal, not just the daemon's idea of it.
    goal = config.goal
    assert goal is not None
    assert math.hypot(status["x_m"] - goal.x_m, status["y_m"] - goal.y_m) < goal.tolerance_m + 1
    assert result.min_clearance_m > 0.0
    # The driver asked for the streams it needs at its rate; the autopilot obeyed. The ranges
    # came from the lidar beside it: nothing asked ArduPilot for a range stream (it has no
    # OBSTACLE_DISTANCE stream; PX4's is asked for in test_px4_...obstacle_distance below).
    assert status["intervals_s"]["32"] == pytest.approx(0.02)
    assert status["intervals_s"]["30"] == pytest.approx(0.02)
    assert status["intervals_s"]["330"] is None
    assert status["intervals_s"]["132"] is None
    assert stats.setpoints_sent > 500
    assert stats.bad_packets == 0
    assert stats.malformed_messages == 0
    print(f"paper arena crossed through the autopilot in {elapsed_s:.1f} s")


def test_silent_autopilot_stops_the_setpoints_and_faults_then_a_restart_recovers() -> None:
    port = free_udp_port()
    config = rover_config(port, observation_age_s=0.25, heartbeat_timeout_s=1.5)
    with autopilot(port, "--guided-timeout", "1.0") as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 3.0)
        ap.control(cmd="silent", on=True)
        silent_at = time.monotonic()
        # Three layers notice, in this order: the loop's safety filter (pose older than 0.25 s:
        # zero set-points), the driver's own pose age (0.5 s: no set-points at all, driver in
        # FAULT) and its heartbeat watchdog (1.5 s: the link counted as lost).
        fault = run.event("fault", timeout_s=5.0)
        assert "stale pose" in fault.detail
        deadline = time.monotonic() + 5.0
        while run.driver.stats.heartbeat_losses == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        detected_s = time.monotonic() - silent_at
        assert isinstance(run.driver.fault, DriverTimeoutError)
        assert "stale pose" in str(run.driver.fault)
        assert run.driver.stats.heartbeat_losses == 1
        # The last heartbeat came up to 1 s before the silence began.
        assert 0.4 < detected_s < 2.5
        assert not run.driver.commanding
        # Nothing but the final zero set-points after the fault.
        count = settled(ap, "setpoints_while_silent")["setpoints_while_silent"]
        time.sleep(1.0)
        assert ap.status()["setpoints_while_silent"] == count
        # The rover stopped by its own guided timeout.
        assert ap.status()["speed_mps"] == 0.0
        # The autopilot comes back: counted, but no motion resumes (faults are final).
        ap.control(cmd="silent", on=False)
        before = ap.status()
        time.sleep(1.5)
        after = ap.status()
        assert run.driver.stats.heartbeat_recoveries >= 1
        assert after["setpoints"] == before["setpoints"]
        assert after["x_m"] == before["x_m"]
        assert run.service.state.value == "fault"
        result = run.stop()
        assert result.fault is not None
        # Recovery: the daemon is started again, repeats the hand-shake and drives on.
        again = ServiceThread(config, duration_s=10.0).start()
        moved = ap.wait_for("motion after the restart", lambda s: s["x_m"] > after["x_m"] + 5.0)
        assert again.driver.commanding
        assert again.service.state.value == "active"
        again.stop()
        assert not moved["collided"]


@pytest.mark.parametrize(
    ("action", "words"), [("mode", "switched to MANUAL"), ("disarm", "disarmed")]
)
def test_pilot_takes_over_and_the_daemon_does_not_fight(action: str, words: str) -> None:
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 3.0)
        if action == "mode":
            ap.control(cmd="mode", mode="MANUAL")
        else:
            ap.control(cmd="disarm")
        fault = run.event("fault", timeout_s=3.0)
        assert words in fault.detail
        assert "pilot" in fault.detail
        before = settled(ap, "setpoints")
        time.sleep(1.5)
        after = ap.status()
        run.stop()
    # No set-point after the takeover, no attempt to switch back or re-arm.
    assert after["setpoints"] == before["setpoints"]
    assert after["mode"] == ("MANUAL" if action == "mode" else "GUIDED")
    assert after["armed"] is (action == "mode")
    mode_commands = [c for c in after["commands"] if c.startswith(("176:", "400:"))]
    assert mode_commands == ["176:ACCEPTED", "400:ACCEPTED"]
    assert after["speed_mps"] == 0.0


def test_messages_from_another_system_are_ignored() -> None:
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 3.0)
        for _ in range(3):
            ap.control(cmd="foreign")
            time.sleep(0.2)
        status = ap.wait_for("more motion", lambda s: s["x_m"] > 15.0)
        stats = run.driver.stats
        state = run.service.state.value
        last = run.service.last.pose  # the newest tick's pose
        run.stop()
    assert state == "active", run.events
    assert stats.foreign_messages >= 12
    # The foreign "far away" pose never reached the controller.
    assert abs(last.x_m - status["x_m"]) < 5.0
    assert abs(last.y_m) < 5.0
    assert not status["collided"]


def test_garbage_and_out_of_range_values_are_counted_and_ignored() -> None:
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 3.0)
        for _ in range(3):
            sent = ap.control(cmd="garbage")["sent"]
            time.sleep(0.2)
        status = ap.wait_for("more motion", lambda s: s["x_m"] > 20.0)
        stats = run.driver.stats
        state = run.service.state.value
        last = run.service.last.pose  # the newest tick's pose
        run.stop()
    assert sent == {"random": 5, "truncated": 1, "bad_crc": 1, "out_of_range": 5}
    assert state == "active", run.events
    # UDP may drop a datagram on a loaded machine: every burst must show, not every packet.
    assert stats.bad_packets >= 3
    assert stats.malformed_messages >= 3
    assert math.isfinite(last.x_m)
    assert math.isfinite(last.yaw_rad)
    assert abs(last.yaw_rad) < 1.0
    assert not status["collided"]


def test_a_refused_arm_fails_start_up_with_the_autopilots_result() -> None:
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG)
    with autopilot(port, "--refuse-arm") as ap:
        driver = MavlinkDriver(config.driver_options, config.robot)
        with driver:
            driver.configure()
            with pytest.raises(DriverInitializationError) as refused:
                driver.activate()
        status = ap.status()
    assert "arm: refused by the autopilot: MAV_RESULT_FAILED (4)" in str(refused.value)
    assert status["nonzero_setpoints"] == 0
    assert not status["armed"]


def test_px4_offboard_streams_obstacle_distance_and_drives_round_the_first_obstacles() -> None:
    """PX4 streams OBSTACLE_DISTANCE (streams/OBSTACLE_DISTANCE.hpp, increment_f): the driver
    asks for it, enters OFFBOARD after streaming set-points and steers round obstacles on it."""
    port = free_udp_port()
    config = rover_config(
        port,
        path=PROXIMITY_CONFIG,
        autopilot=AutopilotKind.PX4,
        ranges=RangeMessages.OBSTACLE_DISTANCE,
    )
    with autopilot(port, "--identity", "px4") as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        status = wait_for_motion(ap, run, 120.0, 25.0)  # past the first group of obstacles
        assert run.driver.autopilot is MavAutopilot.PX4
        stats = run.driver.stats
        run.stop()
    assert status["mode"] == "OFFBOARD"
    assert not status["collided"]
    assert status["failsafes"] == 0
    assert "176:ACCEPTED" in status["commands"]
    assert "176:TEMPORARILY_REJECTED" not in status["commands"]
    assert status["intervals_s"]["330"] == pytest.approx(0.02)
    assert status["intervals_s"]["32"] == pytest.approx(0.02)
    assert stats.invalid_sectors == 0
    # PX4 fixes its heartbeat rate: that request was refused, a warning, nothing more.
    assert stats.refused_streams == 1
    assert any(e.kind == "driver_warning" and "HEARTBEAT" in e.detail for e in run.events)


def test_heartbeat_watchdog_faults_the_driver_and_stops_setpoints() -> None:
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG, heartbeat_timeout_s=1.2)
    with autopilot(port) as ap:
        driver = MavlinkDriver(config.driver_options, config.robot)
        with driver:
            driver.configure()
            driver.activate()
            driver.write(VelocityCommand(1.0, 0.0))
            ap.control(cmd="silent", on=True)
            deadline = time.monotonic() + 5.0
            while driver.fault is None and time.monotonic() < deadline:
                time.sleep(0.02)
            with pytest.raises(DriverTimeoutError, match="no heartbeat from autopilot 1"):
                driver.write(VelocityCommand(1.0, 0.0))
            assert driver.state is DriverState.FAULT
            assert not driver.commanding
            stats = driver.stats
        status = ap.status()
    # The zero set-points sent into the silence (and the command, if it crossed the silence on
    # the wire), then nothing.
    stop = MavlinkDriver.STOP_SETPOINTS
    assert stop <= status["setpoints_while_silent"] <= stop + 1
    assert stats.heartbeat_losses == 1


def test_the_shipped_rover_config_starts_idle_holds_the_rover_then_drives_to_nfdrive_goal(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """configs/mavlink_rover.toml as shipped (no ``[goal]``) against the emulated ArduPilot:
    the daemon starts idle and holds the rover with zero set-points, fed often enough that
    GUIDED's own timeout never fires; ``state`` and ``status`` name no goal; ``nfdrive resume``
    is refused; ``nfdrive goal X Y`` drives it there.

    What an idle daemon sends ArduPilot: SET_POSITION_TARGET_LOCAL_NED in BODY_NED, velocity
    and yaw rate only, all zero. Rover/GCS_Mavlink.cpp handles it as
    ``set_desired_turn_rate_and_speed(0, 0)``; Rover/mode_guided.cpp ``ModeGuided::update``
    (SubMode::TurnRateAndSpeed) then steers at zero rate to zero speed, and after 3 s without
    a set-point calls ``stop_vehicle()``: either way the rover holds, nothing else.
    """
    from nfdrive.cli import main
    from nfdrive.client import RobotView, format_fleet
    from nfdrive.operate import EXIT_OK, EXIT_REFUSED

    from .daemon_helpers import free_port, service_thread, wait_for

    port = free_udp_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    shipped = rover_config(port)
    config = dataclasses.replace(
        shipped,
        goal=load_config(ROVER_CONFIG).goal,  # the shipped file's: none
        zenoh=dataclasses.replace(shipped.zenoh, enabled=True, listen=(endpoint,)),
    )
    assert config.goal is None
    idle_setpoints = 100  # two seconds of ticks at 50 Hz
    with autopilot(port) as ap:
        start = ap.status()
        service = Service(config, MonotonicClock(), driver=create_driver(config), zenoh=True)
        at = ["--robot", "rover1", "--connect", endpoint, "--timeout", "20"]
        with service_thread(service, endpoint) as (robot, results):
            ap.wait_for(
                "idle set-points",
                lambda s: s["setpoints"] >= start["setpoints"] + idle_setpoints,
                30.0,
            )
            status = robot.status()
            assert (status["lifecycle"], status["mode"]) == ("active", "idle"), status
            assert (status["goal"], status["distance_to_goal_m"]) == (None, None), status
            state = robot.state()
            assert (state["mode"], state["goal"], state["distance_to_goal_m"]) == (
                "idle",
                None,
                None,
            ), state
            # The monitor's row: no distance to a goal nobody gave.
            row = format_fleet([RobotView("rover1", state=state)]).splitlines()[1].split()
            assert row[:4] == ["rover1", "yes", "active", "idle"], row
            assert row[6] == "-", row  # the goal column
            held = ap.status()
            # Every set-point was zero, in the frame ArduPilot obeys, and the last is fresh:
            # GUIDED's 3 s timeout never starts (it would only stop the rover anyway).
            assert held["nonzero_setpoints"] == 0, held
            assert set(held["frames"]) == {"8"}, held  # MAV_FRAME_BODY_NED
            assert held["last_setpoint_age_s"] < 3.0, held
            assert held["mode"] == "GUIDED", held
            assert held["armed"], held
            # The autopilot's own pose: had any tick commanded motion, the rover would have
            # covered at least half a tick's acceleration over one tick, a * dt^2 / 2.
            period_s = config.service.period_ns / 1e9
            least_m = 0.5 * config.robot.max_linear_accel_mps2 * period_s**2
            moved_m = math.hypot(held["x_m"] - start["x_m"], held["y_m"] - start["y_m"])
            assert moved_m < least_m, (start, held)
            assert held["speed_mps"] == 0.0, held
            capsys.readouterr()
            assert main(["resume", *at]) == EXIT_REFUSED
            assert "idle: no goal to resume: send cmd/goal" in capsys.readouterr().err
            # 40 m straight ahead (the arena's first obstacle is beyond 80 m).
            assert main(["goal", "40", "0", "--tolerance", "3", *at]) == EXIT_OK
            assert "goal (40, 0) m within 3 m: accepted" in capsys.readouterr().out
            # About 3 s at 15 m/s: a no-hang bound for a loaded machine.
            wait_for(lambda: robot.status()["mode"] in ("reached", "fault"), 40.0, "the goal")
            status = robot.status()
            assert status["mode"] == "reached", status
            assert status["goal"] == {"x_m": 40.0, "y_m": 0.0, "tolerance_m": 3.0}, status
            state = robot.state()
            assert state["goal"] == status["goal"], state
        there = ap.wait_for("the rover to stop", lambda s: s["speed_mps"] == 0.0, 10.0)
    assert results[0].reached, results[0]
    assert not there["collided"]
    assert math.hypot(there["x_m"] - 40.0, there["y_m"]) < 3.0 + 1.0, there


def test_the_shipped_rover_configs_check(capsys: pytest.CaptureFixture[str]) -> None:
    from nfdrive.cli import main

    for path in (ROVER_CONFIG, PROXIMITY_CONFIG):
        assert main(["check", str(path)]) == 0
        out = capsys.readouterr().out
        assert "driver mavlink" in out
        # Hardware starts idle: no [goal], the robot held until an operator sends one.
        assert "starts idle and waits for a goal on nfdrive/rover1/cmd/goal" in out
        config = load_config(path)
        assert config.goal is None
        assert config.robot.radius_m == 2.0
        assert config.driver_options.connection.startswith("udpin:127.0.0.1:")
    # The lidar beside the autopilot: pose and actuation from MAVLink, the scan from it.
    rover = load_config(ROVER_CONFIG)
    assert rover.ranges == "sim_lidar"
    assert rover.driver_options.ranges is RangeMessages.NONE
    assert load_config(PROXIMITY_CONFIG).driver_options.ranges is RangeMessages.DISTANCE_SENSOR


@contextmanager
def mavproxy(master_port: int, out_port: int, state_dir: Path) -> Iterator[subprocess.Popen[str]]:
    """MAVProxy as a router: the autopilot's link in, the daemon's link out, no modules."""
    if importlib.util.find_spec("MAVProxy") is None:
        missing = "MAVProxy is not installed (the heavy extra: pip install -e '.[mavproxy]')"
        if os.environ.get("NFDRIVE_REQUIRE_MAVPROXY") == "1":  # .ci/run: a failure, not a skip
            pytest.fail(missing)
        pytest.skip(missing)
    # As a module of this interpreter: a mavproxy.py on PATH may belong to another Python.
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{master_port}",
            f"--out=udpout:127.0.0.1:{out_port}",
            "--daemon",
            "--non-interactive",
            "--default-modules=",
            f"--state-basedir={state_dir}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=state_dir,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)


def test_daemon_through_mavproxy_as_a_router(tmp_path: Path) -> None:
    """autopilot -> MAVProxy (udpin) -> MAVProxy --out (udpout) -> the daemon (udpin)."""
    router_port = free_udp_port()
    daemon_port = free_udp_port()
    with mavproxy(router_port, daemon_port, tmp_path), autopilot(router_port) as ap:
        run = ServiceThread(rover_config(daemon_port), duration_s=30.0).start()
        try:
            status = wait_for_motion(ap, run, 20.0)
            assert status["mode"] == "GUIDED"
            assert status["armed"] is True
        finally:
            run.stop()
