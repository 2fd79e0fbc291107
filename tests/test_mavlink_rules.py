"""The MAVLink driver against the autopilots' own rules (issue 12), one or more tests per defect.

Two kinds of test: the emulator's rules themselves, driven by a bare MAVLink peer (each rule as
read in ArduPilot's or PX4's source, see ``sim/emulators/autopilot.py``), and the daemon's
behaviour a user would notice against that emulator. Every test here failed on the driver or the
emulator before issue 12 (see the issue's report for how that was checked).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import logging
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from nfdrive.drivers.mavlink import AutopilotKind, MavlinkDriver, RangeMessages
from nfdrive.drivers.mavlink._pymavlink import mavlink
from nfdrive.drivers.mavlink.protocol import (
    IGNORE_ACCELERATION,
    TYPE_MASK_VELOCITY_YAW_RATE,
    MavCmd,
    MavFrame,
    MavResult,
    MsgId,
    RoverMode,
)
from nfdrive.drivers.ranges import RangeComposedDriver, RangeSource
from nfdrive.errors import DriverInitializationError
from nfdrive.interfaces import Goal2D, Pose2D, RangeScan, RobotSpec
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.runtime.config import parse_config
from nfdrive.runtime.service import create_driver

from .mavlink_helpers import (
    PROXIMITY_CONFIG,
    REPO,
    ROVER_CONFIG,
    RawCompanion,
    ServiceThread,
    autopilot,
    free_udp_port,
    open_arena,
    rover_config,
    still,
    wait_for_motion,
    with_arena,
)

DEG = math.pi / 180.0


# -- defect 1: the direction of travel is the sign of vx ----------------------------------------
def test_ardupilot_emulator_reverses_on_a_negative_vx_even_in_local_ned(tmp_path: Path) -> None:
    """Rover/GCS_Mavlink.cpp: with velocity and yaw rate, speed_dir is the sign of vx "even
    though the frame may have been provided in MAV_FRAME_LOCAL_NED". Heading south, a LOCAL_NED
    velocity of 2 m/s south (vx = -2) drives 2 m/s *backwards*, that is north."""
    port = free_udp_port()
    south = open_arena(tmp_path, math.pi)  # world yaw pi: heading south
    with autopilot(port, arena=south) as ap:
        peer = RawCompanion(port)
        try:
            peer.wait("HEARTBEAT")
            assert peer.command(MavCmd.DO_SET_MODE, 1.0, float(RoverMode.GUIDED)) == 0
            assert peer.command(MavCmd.COMPONENT_ARM_DISARM, 1.0) == 0
            peer.stream(1.0, MavFrame.LOCAL_NED, TYPE_MASK_VELOCITY_YAW_RATE, -2.0, 0.0, 0.0)
            status = ap.status()
            # BODY_FRD is dropped silently, and so is a set-point that does not ignore the
            # accelerations.
            peer.stream(0.3, MavFrame.BODY_FRD, TYPE_MASK_VELOCITY_YAW_RATE, 2.0, 0.0, 0.0)
            peer.stream(
                0.3, MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE & ~IGNORE_ACCELERATION, 2, 0, 0
            )
            ignored = ap.status()
        finally:
            peer.close()
    assert status["x_m"] > 1.0  # north of the start: it backed up
    assert status["speed_mps"] == pytest.approx(-2.0)
    assert abs(math.remainder(status["yaw_rad"] - math.pi, 2 * math.pi)) < 0.01  # still south
    assert ignored["ignored_setpoints"] - status["ignored_setpoints"] >= 8


def test_ardupilot_emulator_keeps_its_guided_target_through_a_disarm(tmp_path: Path) -> None:
    """handle_set_position_target_local_ned sets the target whether armed or not, and
    ModeGuided::update stops only 3 s after the last set-point: a pilot who disarms and re-arms
    at once in GUIDED gets the old target back."""
    port = free_udp_port()
    with autopilot(port, arena=open_arena(tmp_path, 0.0)) as ap:
        peer = RawCompanion(port)
        try:
            peer.wait("HEARTBEAT")
            assert peer.command(MavCmd.DO_SET_MODE, 1.0, float(RoverMode.GUIDED)) == 0
            assert peer.command(MavCmd.COMPONENT_ARM_DISARM, 1.0) == 0
            peer.stream(0.5, MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE, 2.0, 0.0, 0.0)
            ap.control(cmd="disarm")
            stopped = still(ap, 0.3)
            ap.control(cmd="arm")  # no set-point since the disarm
            moved = still(ap, 0.5)
        finally:
            peer.close()
    assert stopped < 0.05
    assert moved > 0.5


def test_px4_emulator_leaves_offboard_when_even_zero_set_points_stop() -> None:
    """offboardCheck.cpp: the signal is the stream, not its values; failsafe.cpp: armed in
    OFFBOARD without it, the vehicle holds, and HEARTBEAT.hpp reports MAV_STATE_CRITICAL."""
    port = free_udp_port()
    with autopilot(port, "--identity", "px4") as ap:
        peer = RawCompanion(port)
        try:
            peer.wait("HEARTBEAT")
            peer.stream(0.5, MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0)
            assert peer.command(MavCmd.DO_SET_MODE, 1.0, 6.0) == MavResult.ACCEPTED
            peer.stream(0.3, MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0)
            assert peer.command(MavCmd.COMPONENT_ARM_DISARM, 1.0) == MavResult.ACCEPTED
            peer.stream(0.3, MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0)
            streaming = ap.status()
            time.sleep(1.3)  # COM_OF_LOSS_T is 1 s
            lost = ap.status()
        finally:
            peer.close()
    assert streaming["mode"] == "OFFBOARD"
    assert lost["mode"] == "HOLD"
    assert lost["system_status"] == 5  # MAV_STATE_CRITICAL
    assert lost["failsafes"] == 1


QUADRANTS = {  # world yaw (counter-clockwise from north): the heading's quadrant
    "north-east": -45.0 * DEG,
    "south-east": -135.0 * DEG,
    "south-west": 135.0 * DEG,
    "north-west": 45.0 * DEG,
}


@pytest.mark.parametrize("quadrant", sorted(QUADRANTS))
def test_reaches_goals_behind_and_beside_in_every_heading_quadrant(
    quadrant: str, tmp_path: Path
) -> None:
    """From a start heading into each quadrant: a goal 8 m behind, then 8 m to the left of the
    start, then 8 m to its right. Every quadrant has a leg whose heading points more than
    90 degrees from north, where a LOCAL_NED velocity had ArduPilot drive backwards."""
    yaw = QUADRANTS[quadrant]
    arena = open_arena(tmp_path, yaw)
    port = free_udp_port()
    # At the shipped 5 m/s and 1.5 rad/s: much faster, the rover circles a goal this close.
    config = with_arena(rover_config(port, fast=False), arena)
    goals = [
        Goal2D(8.0 * math.cos(yaw + turn), 8.0 * math.sin(yaw + turn), 1.0)
        for turn in (math.pi, math.pi / 2, -math.pi / 2)
    ]
    with autopilot(port, arena=arena) as ap:
        for goal in goals:
            run = ServiceThread(dataclasses.replace(config, goal=goal), duration_s=30.0).start()
            try:
                run.event("outcome_reached", timeout_s=20.0)
            finally:
                run.stop()
            status = ap.wait_for("the rover to stop", lambda s: s["speed_mps"] == 0.0, 5.0)
            # The autopilot's own pose is at the goal.
            assert math.hypot(status["x_m"] - goal.x_m, status["y_m"] - goal.y_m) < 2.0, status
    assert set(status["frames"]) == {str(int(MavFrame.BODY_NED))}
    assert not status["collided"]


# -- defect 2: ranges that real set-ups give ----------------------------------------------------
def test_obstacle_distance_alone_is_refused_at_start_naming_the_stream() -> None:
    """ArduPilot has no OBSTACLE_DISTANCE stream (GCS_Common.cpp: no ap_message for it, so
    SET_MESSAGE_INTERVAL fails): as the only range source that cannot start."""
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG, ranges=RangeMessages.OBSTACLE_DISTANCE)
    with autopilot(port) as ap:
        driver = MavlinkDriver(config.driver_options, config.robot)
        with driver, pytest.raises(DriverInitializationError) as refused:
            driver.configure()
        status = ap.status()
    text = str(refused.value)
    assert "SET_MESSAGE_INTERVAL OBSTACLE_DISTANCE (330)" in text
    assert "MAV_RESULT_FAILED (4)" in text
    assert "only source of the ranges" in text
    assert "330:FAILED" not in status["commands"]  # commands log the id of the command: 511
    assert f"{int(MavCmd.SET_MESSAGE_INTERVAL)}:FAILED" in status["commands"]


def test_both_range_messages_warn_about_obstacle_distance_and_drive_on_distance_sensor() -> None:
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG, ranges=RangeMessages.BOTH)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        status = wait_for_motion(ap, run, 20.0)
        stats = run.driver.stats
        state = run.service.state.value
        run.stop()
    warnings = [e.detail for e in run.events if e.kind == "driver_warning"]
    assert any("OBSTACLE_DISTANCE" in w and "MAV_RESULT_FAILED" in w for w in warnings), warnings
    assert state == "active"
    assert stats.refused_streams == 1
    assert status["intervals_s"][str(int(MsgId.DISTANCE_SENSOR))] == pytest.approx(0.02)
    assert status["intervals_s"][str(int(MsgId.OBSTACLE_DISTANCE))] is None


def wall_arena(tmp_path: Path) -> Path:
    """A long wall 10 m ahead of the rover (heading north)."""
    path = tmp_path / "wall.toml"
    path.write_text(
        'name = "wall"\n\n[start]\nx_m = 0.0\ny_m = 0.0\nyaw_rad = 0.0\n\n'
        "[goal]\nx_m = -20.0\ny_m = 0.0\ntolerance_m = 1.0\n\n"
        "[[segment]]\nstart = [10.0, -40.0]\nend = [10.0, 40.0]\n"
    )
    return path


def test_distance_sensor_sectors_make_a_scan_of_sectors_as_wide_as_ardupilots_proximity(
    tmp_path: Path,
) -> None:
    """ArduPilot sends its 8 proximity sectors as DISTANCE_SENSOR, id 10 + i, orientation i,
    horizontal_fov 0 (GCS_Common.cpp send_proximity): 8 readings, 45 degrees wide each."""
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG)
    with autopilot(port, "--radius", "1.0", arena=wall_arena(tmp_path)):
        driver = MavlinkDriver(config.driver_options, config.robot)
        with driver:
            driver.configure()
            time.sleep(0.2)  # configure returns at the first reading; the burst has 8
            scan = driver.read(time.monotonic_ns()).scan
    assert scan.angles_rad.size == 8
    assert scan.widths_rad is not None
    assert np.allclose(scan.widths_rad, 45.0 * DEG)
    order = np.argsort(np.mod(-scan.angles_rad, 2 * math.pi))  # clockwise from the front
    angles = np.mod(-scan.angles_rad[order], 2 * math.pi)
    assert np.allclose(angles, np.arange(8) * 45.0 * DEG)
    ranges = scan.ranges_m[order]
    assert ranges[0] == pytest.approx(10.0, abs=0.02)  # the wall ahead
    assert ranges[4] == math.inf  # nothing behind


@pytest.fixture
def ring_bus() -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel="nfdrive-ring-test")
    try:
        yield bus
    finally:
        bus.shutdown()


def test_can_ring_as_a_range_source_reads_the_emulated_ring(ring_bus: can.BusABC) -> None:
    """The CAN ring beside a base that is not on CAN: its frames decoded by the ring's own code."""
    from nfdrive.drivers.can.diffdrive import RingConfig
    from nfdrive.drivers.can.ring_source import CanRingSource, CanRingSourceConfig
    from nfdrive.sim.emulators.can_devices import EmulatedRangeRing
    from nfdrive.sim.sensor import RangeSensor
    from nfdrive.sim.world import World

    class Sender:
        def send_message(self, can_id: int, data: bytes) -> None:
            ring_bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    ring = RingConfig()
    layout_count = 48
    sensor = RangeSensor(beams=layout_count, fov_rad=2 * math.pi, range_max_m=ring.range_max_m)
    world = World(circles=np.array([[6.0, 0.0, 1.0]]))
    emulated = EmulatedRangeRing(
        Sender(),  # type: ignore[arg-type]
        ring.dbc_path,
        ring.message,
        ring.status_message,
        sensor,
        rate_hz=20.0,
    )
    robot = RobotSpec(0.5, 1.0, 1.0, 1.0, 1.0)
    source = CanRingSource(CanRingSourceConfig(channel="nfdrive-ring-test"), robot)
    truth = sensor.scan(world, Pose2D(0.0, 0.0, 0.0), 0)
    import threading

    stop = threading.Event()

    def send() -> None:
        while not stop.is_set():
            emulated.send_sweep(list(truth.ranges_m))
            stop.wait(0.05)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    try:
        source.open()
        scan = source.read(time.monotonic_ns(), Pose2D(0.0, 0.0, 0.0))
        counters = source.diagnostics()
    finally:
        stop.set()
        sender.join(timeout=2.0)
        source.close()
    hit = np.isfinite(truth.ranges_m)
    assert scan.angles_rad.size == layout_count
    assert np.allclose(scan.ranges_m[hit], truth.ranges_m[hit], atol=0.02)
    assert not np.isfinite(scan.ranges_m[~hit]).any()
    assert int(counters["sweeps"]) >= 1
    assert counters["unknown_id"] == 0


class ThirdPartyRanges(RangeSource):
    """A range source as a third party ships it: a fixed wall ahead."""

    name = "wall_ahead"

    def read(self, now_ns: int, pose: Pose2D) -> RangeScan:
        angles = np.array([0.0])
        return RangeScan(now_ns, angles, np.array([3.0]), 10.0)


def test_a_third_party_range_source_from_the_entry_point_group_joins_the_mavlink_base(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from nfdrive.drivers import registry

    point = EntryPoint(
        name="wall_ahead",
        value=f"{__name__}:ThirdPartyRanges",
        group=registry.RANGE_SOURCE_GROUP,
    )
    real = importlib.metadata.entry_points

    def entry_points(*, group: str) -> Any:
        return [point] if group == registry.RANGE_SOURCE_GROUP else real(group=group)

    monkeypatch.setattr(registry, "entry_points", entry_points)
    text = ROVER_CONFIG.read_text().replace('ranges = "sim_lidar"', 'ranges = "wall_ahead"')
    # The lidar's table out, up to the (commented) goal that ends the file.
    text = text[: text.index("[driver.sim_lidar]")] + text[text.index("# No [goal]") :]
    config = parse_config(text, name="third.toml", base_dir=ROVER_CONFIG.parent)
    assert isinstance(config, PlanarConfig)
    assert config.ranges == "wall_ahead"
    driver = create_driver(config)
    assert isinstance(driver, RangeComposedDriver)
    assert isinstance(driver.source, ThirdPartyRanges)
    assert driver.base.external_ranges  # type: ignore[attr-defined]
    assert "wall_ahead" in registry.available_range_sources()


def test_a_mavlink_base_without_ranges_and_no_range_source_refuses_to_drive_blind() -> None:
    port = free_udp_port()
    config = rover_config(port)  # ranges = "none", but built without [driver] ranges here
    with autopilot(port):
        driver = MavlinkDriver(config.driver_options, config.robot)
        with driver, pytest.raises(DriverInitializationError, match="drive blind"):
            driver.configure()


# -- defect 3: PX4 OFFBOARD needs the set-point stream all along -----------------------------------
def test_px4_offboard_is_entered_and_armed_without_an_offboard_loss() -> None:
    """PX4 arms in OFFBOARD only with the offboard signal (checks/modeCheck.cpp), and holds
    when it pauses for COM_OF_LOSS_T (failsafe.cpp); 0.5 s here, a common setting."""
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG, autopilot=AutopilotKind.PX4)
    with autopilot(port, "--identity", "px4", "--offboard-timeout", "0.5") as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        status = wait_for_motion(ap, run, 20.0)
        run.stop()
    assert status["mode"] == "OFFBOARD"
    assert status["armed"]
    assert status["failsafes"] == 0
    assert "fault" not in run.kinds()
    assert "400:ACCEPTED" in status["commands"]


def test_px4_offboard_loss_is_named_as_such_not_as_a_pilot() -> None:
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG, autopilot=AutopilotKind.PX4)
    with autopilot(port, "--identity", "px4") as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 10.0)
        ap.control(cmd="drop_setpoints", seconds=1.6)  # a lossy link: PX4 hears nothing
        fault = run.event("fault", timeout_s=5.0)
        moved = still(ap, 1.0)
        # The link back, PX4 returns to OFFBOARD by itself (the pilot's mode), held at zero...
        back = ap.wait_for("OFFBOARD again", lambda s: s["mode"] == "OFFBOARD", 5.0)
        held = still(ap, 0.5)
        # ... and the rover moves again only after cmd/reset and cmd/resume.
        run.command("cmd/reset")
        x_before = ap.status()["x_m"]
        run.command("cmd/resume")
        ap.wait_for("motion after resume", lambda s: s["x_m"] > x_before + 3.0)
        run.stop()
    assert "offboard-loss failsafe" in fault.detail, fault.detail
    assert "HOLD" in fault.detail
    assert "pilot" not in fault.detail
    assert moved < 0.1
    assert held < 0.1
    assert back["failsafes"] == 1


# -- defect 4: a loss of authority means zero, and motion only after cmd/resume ------------------
def test_after_a_pilot_disarm_a_quick_rearm_does_not_move_the_rover_until_resume() -> None:
    """ArduPilot keeps its GUIDED target through a disarm (handle_set_position_target_local_ned
    does not look at arming): the driver must zero it."""
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=40.0).start()
        wait_for_motion(ap, run, 10.0)
        ap.control(cmd="disarm")
        fault = run.event("fault", timeout_s=3.0)
        time.sleep(0.3)
        ap.control(cmd="arm")  # the pilot re-arms at once, still in GUIDED
        moved_after_rearm = still(ap, 1.5)
        run.command("cmd/reset")
        moved_after_reset = still(ap, 1.0)
        x_before = ap.status()["x_m"]
        run.command("cmd/resume")
        resumed = ap.wait_for("motion after resume", lambda s: s["x_m"] > x_before + 3.0)
        run.stop()
    assert "the pilot disarmed" in fault.detail
    assert moved_after_rearm < 0.05
    assert moved_after_reset < 0.05
    assert not resumed["collided"]


# -- defect 5: pilot actions between 1 Hz heartbeats ------------------------------------------
def test_a_short_hold_by_the_pilot_is_seen_and_stops_the_rover() -> None:
    """The pilot flicks to HOLD for 0.4 s right after a heartbeat: with 1 Hz heartbeats nobody
    sees it; the driver asks for 10 Hz (HEARTBEAT has an ap_message, GCS_Common.cpp)."""
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 10.0)
        ap.control(cmd="mode_pulse", mode="HOLD", seconds=0.4)
        fault = run.event("fault", timeout_s=3.0)
        time.sleep(0.6)  # the pulse is over: GUIDED again
        status = ap.status()
        moved = still(ap, 1.0)
        run.stop()
    assert "switched to HOLD" in fault.detail
    assert status["mode"] == "GUIDED"
    assert status["intervals_s"][str(int(MsgId.HEARTBEAT))] == pytest.approx(0.1)
    assert moved < 0.05


# -- defect 6: a reboot that moves the EKF origin --------------------------------------------------
def test_a_reboot_that_moves_the_ekf_origin_faults_and_reset_refuses_it() -> None:
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port, "--init", "0.5") as ap:
        run = ServiceThread(config, duration_s=40.0).start()
        wait_for_motion(ap, run, 10.0)
        ap.control(cmd="reboot", north_m=2.0, east_m=1.0)
        deadline = time.monotonic() + 5.0
        while run.driver.fault is None and time.monotonic() < deadline:
            time.sleep(0.05)
        rebooted = str(run.driver.fault)
        run.event("fault", timeout_s=3.0)
        mark = len(run.events)
        # cmd/reset is answered with the restart's result: here a refusal, with the reason.
        ok, reply = run.service.desk.handle("cmd/reset", None)
        refused = run.event("reset_failed", timeout_s=20.0, after=mark)
        moved = still(ap, 1.0)
        state = run.service.state.value
        run.stop()
    assert "rebooted" in rebooted
    assert "EKF origin moved by 2.24 m" in refused.detail, refused.detail
    assert not ok, reply
    assert "EKF origin moved by 2.24 m" in reply["error"], reply
    assert state == "fault"
    assert "driver_restarted" not in run.kinds()
    assert moved < 0.05


# -- defect 7: start-up ---------------------------------------------------------------------------
def test_start_up_waits_for_initialisation_and_an_ekf_origin(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """ArduPilot refuses to arm while INITIALISING and in GUIDED without a position
    (AP_Arming_Rover), sends LOCAL_POSITION_NED only with an EKF origin (send_local_position)."""
    port = free_udp_port()
    config = rover_config(port)
    caplog.set_level(logging.WARNING, logger="nfdrive.drivers.mavlink.driver")
    # The EKF has its origin (and the rover a position) before the initialisation ends: mode
    # and arming are refused until it does.
    with autopilot(port, "--init", "2.5", "--origin-delay", "1.0") as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        status = wait_for_motion(ap, run, 5.0, timeout_s=20.0)
        run.stop()
    assert "fault" not in run.kinds()
    assert status["armed"]
    progress = [r.getMessage() for r in caplog.records if "waiting for" in r.getMessage()]
    assert progress, caplog.records
    assert "initialising" in progress[0] or "EKF origin" in progress[0]


def test_a_start_up_timeout_is_one_line_and_exit_2(tmp_path: Path) -> None:
    text = ROVER_CONFIG.read_text()
    text = text.replace("udpin:127.0.0.1:14550", f"udpin:127.0.0.1:{free_udp_port()}")
    text = text.replace("connect_timeout_s = 10.0", "connect_timeout_s = 1.0")
    text = text.replace('"arenas/', f'"{REPO / "configs" / "arenas"}/')
    path = tmp_path / "nobody.toml"
    path.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "nfdrive", "run", str(path), "--no-zenoh", "--duration", "10"],
        capture_output=True,
        text=True,
        timeout=60.0,
        env={**os.environ},
        check=False,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("nfdrive: error: ")
    assert "no heartbeat from 1/1" in lines[0]
    assert "Traceback" not in proc.stderr


# -- defect 8: routing -----------------------------------------------------------------------------
def test_replies_go_to_the_autopilot_only_and_its_ids_from_elsewhere_are_ignored() -> None:
    port = free_udp_port()
    config = rover_config(port)
    encoder = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs = encoder.heartbeat_encode(6, 8, 0, 0, 4).pack(encoder)
    spoof_encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    spoof = spoof_encoder.heartbeat_encode(10, 3, 1, int(RoverMode.MANUAL), 3).pack(spoof_encoder)
    with autopilot(port) as ap, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(1.0)
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 5.0)
        for _ in range(3):
            stranger.sendto(gcs, ("127.0.0.1", port))
            # The autopilot's ids, from another address: a disarmed MANUAL rover, if believed.
            stranger.sendto(spoof, ("127.0.0.1", port))
            time.sleep(0.1)
        try:
            got: bytes | None = stranger.recv(65536)
        except TimeoutError:
            got = None
        status = ap.wait_for("more motion", lambda s: s["x_m"] > 15.0)
        stats = run.driver.stats
        state = run.service.state.value
        run.stop()
    assert got is None, "the daemon sent to an address that is not the autopilot's"
    assert stats.foreign_address >= 3
    assert stats.foreign_messages >= 3
    assert state == "active", run.events
    assert not status["collided"]


# -- defect 9: counters, and a vehicle that does not obey --------------------------------------
def test_driver_counters_reach_diagnostics_and_the_log(tmp_path: Path) -> None:
    port = free_udp_port()
    config = rover_config(port)
    log = tmp_path / "rover.mcap"
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0, log_path=log).start()
        wait_for_motion(ap, run, 5.0)
        for _ in range(3):
            ap.control(cmd="garbage")
            time.sleep(0.2)
        time.sleep(1.2)  # counters go to the log at most once a second
        diagnostics = run.service.telemetry.diagnostics(time.monotonic_ns(), run.service)
        run.stop()
    counters = diagnostics["driver"]["counters"]
    assert counters["bad_packets"] >= 3
    assert counters["malformed_messages"] >= 3
    assert counters["setpoints_sent"] > 0
    assert counters["mode"] == "GUIDED"
    logged = [
        json.loads(e.detail) for e in read_log(log, LogData).events if e.kind == "driver_counters"
    ]
    assert logged, "no driver counters in the log"
    assert logged[-1]["bad_packets"] >= 3
    assert logged[-1]["setpoints_sent"] >= counters["setpoints_sent"]
    assert logged[-1]["commands_accepted"] >= 6  # five streams, the mode, the arming


def test_a_vehicle_that_does_not_obey_faults() -> None:
    port = free_udp_port()
    config = rover_config(port)
    with autopilot(port) as ap:
        run = ServiceThread(config, duration_s=30.0).start()
        wait_for_motion(ap, run, 10.0)
        ap.control(cmd="stall", on=True)  # the wheels spin in the mud
        fault = run.event("fault", timeout_s=6.0)
        ap.control(cmd="stall", on=False)
        # cmd/reset runs the driver's start-up again (same link settings, same EKF origin)...
        mark = len(run.events)
        run.command("cmd/reset")
        run.event("driver_restarted", timeout_s=15.0, after=mark)
        x_before = ap.status()["x_m"]
        # ... and only cmd/resume moves the rover.
        assert still(ap, 0.5) < 0.05
        run.command("cmd/resume")
        ap.wait_for("motion after resume", lambda s: s["x_m"] > x_before + 3.0)
        run.stop()
    assert "does not obey" in fault.detail, fault.detail


def test_mavlink_driver_rejects_an_origin_given_by_half(tmp_path: Path) -> None:
    text = PROXIMITY_CONFIG.read_text().replace(
        "max_range_age_s = 0.5", "max_range_age_s = 0.5\norigin_lat_deg = 48.1"
    )
    expected = r"driver\.mavlink\.origin_lon_deg: expected given together"
    with pytest.raises(ValueError, match=expected):
        parse_config(text, name="half.toml", base_dir=tmp_path)


def test_the_configured_ekf_origin_is_checked_at_start() -> None:
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG, origin_lat_deg=48.2, origin_lon_deg=11.5)
    with autopilot(port):
        driver = MavlinkDriver(config.driver_options, config.robot)
        with driver, pytest.raises(DriverInitializationError, match=r"EKF origin moved by \d+"):
            driver.configure()


def test_px4_emulator_takes_any_mode_disarmed_but_offboard_armed_only_with_the_signal() -> None:
    """UserModeIntention::change: disarmed, every mode change is taken; armed, OFFBOARD needs
    the offboard signal (else TEMPORARILY_REJECTED, Commander.cpp)."""
    port = free_udp_port()
    with autopilot(port, "--identity", "px4") as ap:
        peer = RawCompanion(port)
        try:
            peer.wait("HEARTBEAT")
            offboard, manual = (1.0, 6.0), (1.0, 1.0)
            disarmed = peer.command(MavCmd.DO_SET_MODE, *offboard)
            assert peer.command(MavCmd.DO_SET_MODE, *manual) == MavResult.ACCEPTED
            assert peer.command(MavCmd.COMPONENT_ARM_DISARM, 1.0) == MavResult.ACCEPTED
            refused = peer.command(MavCmd.DO_SET_MODE, *offboard)
            peer.stream(0.5, MavFrame.BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0)
            accepted = peer.command(MavCmd.DO_SET_MODE, *offboard)
            status = ap.status()
        finally:
            peer.close()
    assert disarmed == MavResult.ACCEPTED
    assert refused == MavResult.TEMPORARILY_REJECTED
    assert accepted == MavResult.ACCEPTED
    assert status["mode"] == "OFFBOARD"


def test_check_finds_a_missing_arena_of_the_range_source(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from nfdrive.cli import main

    text = ROVER_CONFIG.read_text().replace(
        'arena = "arenas/paper_fig2.toml"', 'arena = "arenas/nowhere.toml"'
    )
    path = tmp_path / "lidar.toml"
    path.write_text(text.replace('"arenas/', f'"{REPO / "configs" / "arenas"}/'))
    assert main(["check", str(path)]) == 2
    assert "nowhere.toml" in capsys.readouterr().err
