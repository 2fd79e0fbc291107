"""Hardware in the loop for the arm: the arm service drives seven emulated CiA 402 joint drives
(``nfdrive.sim.emulators.can_arm``) in cyclic synchronous position over a CAN bus, in real time,
through the paper's fig. 8 scene; a joint that stops heartbeating; the SDO configuration the driver
writes for CSP; targets beyond a joint limit; encoders that read beyond the limits.

The controller's cruise speed is doubled (0.4 m/s; the shipped config: 0.2) to keep the run near
5 s. The tests with a bus parameter run on python-can's ``virtual`` bus always, and on ``vcan0``
too when ``NFDRIVE_TEST_CAN_CHANNEL=vcan0`` (time dilated in an emulated machine).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest

from nfdrive.drivers import DriverState
from nfdrive.drivers.can import CanArmConfig, CanArmDriver
from nfdrive.drivers.can.cia402 import CW_QUICK_STOP, DriveUnits
from nfdrive.errors import ConfigError, DriverInitializationError, DriverOperationError
from nfdrive.interfaces import FloatArray, JointCommand
from nfdrive.io.messages import EventRecord
from nfdrive.kinds.arm import ArmConfig
from nfdrive.kinematics import forward_kinematics
from nfdrive.runtime.clock import MonotonicClock
from nfdrive.runtime.config import load_any_config
from nfdrive.runtime.service import Outcome, RunResult, Service
from nfdrive.sim.arm import FIGURE8
from nfdrive.sim.emulators.can_arm import EmulatedArm

from .can_helpers import (  # noqa: F401 - fixtures
    BUSES,
    CAN_ARM_CONFIG,
    TIME_SCALE,
    FlakyBus,
    Sniffer,
    after_loop_start,
    dilated,
    fresh_channel,
    no_leaked_buses,
    time_scale,
    wait_until,
)

pytestmark = pytest.mark.timeout(60 * TIME_SCALE)


#: The fig. 8 target: the shipped ``configs/can_arm.toml`` has none (it starts idle).
FIG8_GOAL_M = (0.6, 0.15, 0.4)


#: The daemon's run in the Zenoh tests, s: within their own limit of 180 s.
ARM_DAEMON_RUN_S = 170.0


def arm_config(cruise_speed_mps: float = 0.4, **changes: object) -> ArmConfig:
    """``configs/can_arm.toml``, faster, with driver options replaced; the fig. 8 target
    unless ``goal_m`` says otherwise."""
    config = load_any_config(CAN_ARM_CONFIG)
    assert isinstance(config, ArmConfig)
    changes = {"goal_m": FIG8_GOAL_M, "goal_tolerance_m": 0.01, **changes}
    options = dataclasses.replace(config.driver_options, **changes)
    controller = dataclasses.replace(config.controller, cruise_speed_mps=cruise_speed_mps)
    return dataclasses.replace(config, driver_options=options, controller=controller)


@dataclass
class ArmRig:
    """An emulated arm and a driver for it on one channel; both closed by :func:`arm_rig`."""

    arm: EmulatedArm
    driver: RecordingArmDriver
    config: ArmConfig

    @property
    def options(self) -> CanArmConfig:
        """The driver's options."""
        options: CanArmConfig = self.config.driver_options
        return options


class RecordingArmDriver(CanArmDriver):
    """The arm driver, keeping the targets (increments) of every write, in order."""

    def __init__(self, config: CanArmConfig, *, bus: can.BusABC | None = None) -> None:
        super().__init__(config, bus=bus)
        self.sent: list[list[int]] = []
        #: The loop period the master had measured at each write, s.
        self.periods_s: list[float] = []

        #: Called on the loop's thread after every write (a test's trigger), or None.
        self.after_write: Callable[[], None] | None = None

    def _write(self, command: JointCommand) -> None:
        period_s = self._master.period_s
        super()._write(command)
        self.sent.append([drive.current_target() for drive in self.drives])
        self.periods_s.append(period_s)
        if self.after_write is not None:
            self.after_write()


@contextmanager
def arm_rig(
    config: ArmConfig,
    interface: str = "virtual",
    *,
    start_rad: FloatArray | None = None,
    driver_options: CanArmConfig | None = None,
    wrap_bus: Callable[[can.BusABC], can.BusABC] | None = None,
) -> Iterator[ArmRig]:
    """Start the emulated arm (in the fig. 8 start), then build (not configure) the driver,
    which records what it sends; ``wrap_bus`` wraps the driver's bus."""
    channel = fresh_channel(interface)
    options = dataclasses.replace(config.driver_options, interface=interface, channel=channel)
    options = dilated(options, interface)
    config = dataclasses.replace(config, driver_options=options)
    config = dataclasses.replace(config, service=dilated(config.service, interface))
    start = FIGURE8.start_rad if start_rad is None else start_rad
    scale = time_scale(interface)
    arm = EmulatedArm(
        options,
        start,
        bus=can.Bus(interface=interface, channel=channel),
        physics_period_s=EmulatedArm.PHYSICS_PERIOD_S * scale,
    )
    try:
        arm.start()
        mine = options if driver_options is None else driver_options
        driver_bus = (
            None if wrap_bus is None else wrap_bus(can.Bus(interface=interface, channel=channel))
        )
        driver = RecordingArmDriver(
            dataclasses.replace(mine, interface=interface, channel=channel), bus=driver_bus
        )
        try:
            yield ArmRig(arm, driver, config)
        finally:
            try:
                driver.close()
            finally:
                if driver_bus is not None:
                    driver_bus.shutdown()
    finally:
        arm.close()
    assert arm.thread_error is None, f"emulator thread failed: {arm.thread_error!r}"


def at_rest(arm: EmulatedArm) -> bool:
    return bool(np.all(arm.truth().velocities_radps == 0.0))


@pytest.mark.slow
@pytest.mark.parametrize("interface", BUSES)
def test_service_drives_the_emulated_arm_to_the_fig8_target(interface: str) -> None:
    # The controller steps the flange by speed x period each tick: in a dilated machine the
    # speed is divided by the time scale too, so each tick moves the arm as far as at full rate
    # (at 12.5 Hz and full speed one step is 3.2 cm, more than the 2 cm clearance kept: it
    # collided once in four runs). The run ends at its outcome; the duration is a no-hang bound
    # of four times the run at full rate (about 5 s), in the machine's own time.
    # The stale-data limit is 50 ticks here, not the config's 10: this test is about reaching
    # the goal, and on a loaded machine one late reading (0.101 s against 0.100 s) faulted it;
    # the stale-data fault has tests of its own.
    scale = time_scale(interface)
    # The drives' standstill wait on the close is 5 s, not the config's 1 s: on a loaded machine
    # the emulated joints' threads were held up past 1 s, the stop then quick-stopped (SWITCH ON
    # DISABLED, as it should) and the check below of the orderly shutdown failed.
    config = arm_config(cruise_speed_mps=0.4 / scale, standstill_timeout_s=5.0 * scale)
    config = dataclasses.replace(
        config,
        service=dataclasses.replace(
            config.service, max_observation_age_s=50 / config.service.rate_hz
        ),
    )
    with arm_rig(config, interface) as r:
        service = Service(r.config, MonotonicClock(), driver=r.driver)
        # The run ends at its outcome (a daemon would hold the arm at the goal: hold_at_goal).
        result = service.run(duration_s=20.0 * scale, hold_at_goal=False)
        wait_until("joints at rest", lambda: at_rest(r.arm), 1.0)
        truth = r.arm.truth()
        counters = r.driver.counters
        assert r.driver.state is DriverState.CLOSED
        # Every drive was walked back out of OPERATION ENABLED when the driver closed.
        assert {joint.state for joint in r.arm.joints} == {"READY TO SWITCH ON"}
    assert result.outcome is Outcome.REACHED, result
    assert result.fault is None
    goal = r.driver.suggested_goal()
    assert goal is not None
    # The true flange is at the goal: the joint units (gears, a mirrored joint, an offset) and
    # the positions from the TPDOs agree with the emulated encoders.
    flange = forward_kinematics(r.driver.model, truth.positions_rad).position_m
    assert float(np.linalg.norm(flange - goal.position_m)) < 2 * goal.tolerance_m
    assert result.final_x_m == pytest.approx(goal.x_m, abs=2 * goal.tolerance_m)
    assert result.final_y_m == pytest.approx(goal.y_m, abs=2 * goal.tolerance_m)
    # Around the ball, with the margin kept: the controller's view and the emulator's truth.
    assert not truth.collided
    assert truth.min_clearance_m > r.config.controller.clearance_m
    assert result.min_clearance_m > r.config.controller.clearance_m
    # One SYNC per tick, answered by all seven joints; no frame was malformed or unexpected.
    assert counters.syncs >= result.ticks
    assert min(counters.tpdo) >= 0.95 * result.ticks
    assert counters.gate.unknown_id == 0
    assert counters.gate.wrong_length == 0


@pytest.mark.parametrize("interface", BUSES)
def test_a_joint_that_stops_heartbeating_holds_the_arm_and_names_the_node(interface: str) -> None:
    events: list[tuple[int, EventRecord, FloatArray]] = []
    broke_ns: list[int] = []
    stops_at_break: list[int] = []
    stopping_at_fault: list[bool] = []
    targets_at_fault: list[int] = []
    scale = time_scale(interface)
    with arm_rig(arm_config(), interface) as r:

        def stop_heartbeat() -> None:
            with r.arm.lock:
                stops_at_break.extend(len(joint.quick_stops) for joint in r.arm.joints)
            broke_ns.append(time.monotonic_ns())
            r.arm.joints[2].stop_heartbeat()

        # A second after the arm starts moving (the start-up takes longer in an emulated
        # machine), while it is on its way: the fig. 8 run takes about 5 s.
        timer = threading.Timer(1.0, stop_heartbeat)

        def on_event(event: EventRecord) -> None:
            truth = r.arm.truth()
            events.append((time.monotonic_ns(), event, truth.positions_rad))
            if event.kind == "fault" and not stopping_at_fault and stops_at_break:
                with r.arm.lock:
                    stopping_at_fault.extend(
                        len(joint.quick_stops) > before
                        for joint, before in zip(r.arm.joints, stops_at_break, strict=True)
                    )
                    targets_at_fault.extend(joint.target_position for joint in r.arm.joints)
            if event.kind == "start":
                timer.start()

        service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=on_event)
        try:
            result = service.run(duration_s=1.0 + 1.0 * scale)
        finally:
            timer.cancel()
            if timer.is_alive():
                timer.join()
        # The arm stands where the quick stop left it, and stays there.
        wait_until("joints at rest", lambda: at_rest(r.arm), 1.0)
        held = r.arm.positions_rad()
        threading.Event().wait(0.2 * scale)
        assert np.array_equal(r.arm.positions_rad(), held)
        # Disabled: the quick stop ends in SWITCH ON DISABLED, and the shutdown of the driver's
        # close takes it on to READY TO SWITCH ON if it comes after the arm stood still.
        disabled = {"SWITCH ON DISABLED", "READY TO SWITCH ON"}
        assert {joint.state for joint in r.arm.joints} <= disabled
    assert broke_ns, "the fault was never injected"
    faults = [(t, e.detail, q) for t, e, q in events if e.kind == "fault"]
    assert faults, [e.kind for _, e, _ in events]
    at_ns, detail, at_fault = faults[0]
    assert "node 3 (joint 3): no heartbeat" in detail
    assert result.fault is not None
    assert "node 3 (joint 3): no heartbeat" in result.fault
    # Moving until then; seen within three heartbeat periods (plus a stalled thread's worth).
    assert result.path_length_m > 0.1
    period_s = r.options.heartbeat_period_s
    assert 2 * period_s <= (at_ns - broke_ns[0]) / 1e9 <= 3 * period_s + 0.25 * scale
    # Held by the quick stop: every joint began one after the heartbeat broke (the master may
    # halt the drives before the fault event reaches this callback: on a loaded VM it did).
    # From there it braked within v^2 / 2a of the speed it had at that moment, at the quick
    # stop deceleration. A joint not yet stopping when the fault was reported went no further
    # from where it stood then than the targets it was following (the one it had then and the
    # last before its quick stop: no new motion once the fault is seen, however late the loop
    # and the SYNCs run on a loaded machine; a CSP joint that a late SYNC left behind catches up
    # in bursts, up to its drive's limit). Two degrees of slack on each (targets between the
    # two, rounding).
    slack_rad = math.radians(2.0)
    decel_radps2 = r.options.quick_stop_decel_radps2
    for k, (joint, spec) in enumerate(zip(r.arm.joints, r.options.joints, strict=True)):
        starts = joint.quick_stops[stops_at_break[k] :]
        assert starts, f"joint {k + 1} never began a quick stop after the heartbeat broke"
        start, units = starts[0], spec.units()

        def angle_rad(counts: float, units: DriveUnits = units) -> float:
            return (counts - units.offset_counts) * units.rad_per_count

        at_stop_rad = angle_rad(start.position_counts)
        reach_rad = max(
            abs(angle_rad(t) - float(at_fault[k]))
            for t in (targets_at_fault[k], start.target_counts)
        )
        went_rad = abs(at_stop_rad - float(at_fault[k]))
        ran_rad = abs(float(held[k]) - at_stop_rad)
        braking_rad = (start.velocity_counts * units.rad_per_count) ** 2 / (2 * decel_radps2)
        assert stopping_at_fault[k] or went_rad <= reach_rad + slack_rad, (k, went_rad, reach_rad)
        assert ran_rad <= braking_rad + slack_rad, (k, ran_rad, braking_rad)


def sdo_downloads(frames: list[can.Message], node_id: int) -> list[tuple[int, int, int]]:
    """``(index, subindex, value)`` of every expedited SDO download to ``node_id``."""
    out = []
    for msg in frames:
        data = bytes(msg.data)
        if msg.arbitration_id != 0x600 + node_id or data[0] & 0xE2 != 0x22:
            continue
        size = 4 - ((data[0] >> 2) & 0x3) if data[0] & 0x1 else 4
        out.append((data[1] | data[2] << 8, data[3], int.from_bytes(data[4 : 4 + size], "little")))
    return out


@pytest.mark.parametrize("interface", BUSES)
def test_sdo_configuration_and_cyclic_frames_written_by_the_driver_for_csp(interface: str) -> None:
    config = arm_config()
    with arm_rig(config, interface) as r:
        with Sniffer(interface, r.options.channel) as sniffer:
            r.driver.configure()
            r.driver.activate()
            obs = r.driver.read(time.monotonic_ns())
            target = obs.positions_rad + np.radians([1.0, -1.0, 0.5, 0.5, -0.5, 0.2, 2.0])
            r.driver.write(JointCommand(target))
            # That tick's frames, from the RPDO to joint 1 with the new target on (frames come
            # in order, so the whole start-up is in the sniffer by then).
            counts = r.driver.counts_of(target)
            tick = struct.pack("<Hi", 0x000F, counts[0])
            cyclic = sniffer.wait_for(
                lambda i: 0x201 <= i <= 0x207 or i == 0x80,
                8,
                1.0,
                starting=lambda m: m.arbitration_id == 0x201 and bytes(m.data) == tick,
            )
            frames = sniffer.frames()
        node = 3
        joint = r.options.joints[node - 1]
        hold = joint.units().position_counts(float(FIGURE8.start_rad[node - 1]))
        decel = round(r.options.quick_stop_decel_radps2 / abs(joint.units().rad_per_count))
        heartbeat_ms = round(r.options.heartbeat_period_s * 1000)  # 100; dilated on SocketCAN
        deadline_ms = round(r.options.rpdo_deadline_s * 1000)  # 100 too
        consumer_ms = r.options.consumer_timeout_ms  # 3 master heartbeats: 300
        # Everything but the controlwords of the state machine walk, in order.
        writes = [w for w in sdo_downloads(frames, node) if w[0] != 0x6040]
        assert writes == [
            (0x1017, 0, heartbeat_ms),  # heartbeat producer
            (0x1016, 1, (127 << 16) | consumer_ms),  # heartbeat consumer watching node 127
            (0x1029, 1, 0),  # a communication error: NMT pre-operational
            # unused PDOs off first
            (0x1401, 1, 0x80000303),
            (0x1402, 1, 0x80000403),
            (0x1403, 1, 0x80000503),
            (0x1802, 1, 0x80000383),
            (0x1803, 1, 0x80000483),
            # RPDO1: controlword + target position, synchronous, 100 ms deadline
            (0x1400, 1, 0x80000203),
            (0x1400, 2, 1),
            (0x1400, 5, deadline_ms),
            (0x1600, 0, 0),
            (0x1600, 1, 0x60400010),
            (0x1600, 2, 0x607A0020),
            (0x1600, 0, 2),
            (0x1400, 1, 0x00000203),
            # TPDO1: statusword + position actual value; TPDO2: velocity actual value
            (0x1800, 1, 0x80000183),
            (0x1800, 2, 1),
            (0x1A00, 0, 0),
            (0x1A00, 1, 0x60410010),
            (0x1A00, 2, 0x60640020),
            (0x1A00, 0, 2),
            (0x1800, 1, 0x00000183),
            (0x1801, 1, 0x80000283),
            (0x1801, 2, 1),
            (0x1A01, 0, 0),
            (0x1A01, 1, 0x606C0020),
            (0x1A01, 0, 1),
            (0x1801, 1, 0x00000283),
            (0x6007, 0, 3),  # lost master or RPDOs: quick stop
            (0x605A, 0, 2),  # quick stop: brake on the quick stop ramp, then disable
            (0x605B, 0, 1),  # shutdown: brake on the slow down ramp, then disable
            (0x605C, 0, 1),  # disable operation: the same
            (0x6084, 0, decel),  # the slow down ramp
            (0x6060, 0, 8),  # cyclic synchronous position
            (0x607A, 0, hold),  # the target where the joint stands
            (0x6085, 0, decel),  # quick stop deceleration in the joint's units
        ]
        # What every emulated drive holds now is what the driver wrote, re-read as a drive does.
        for k, drive in enumerate(r.arm.joints, 1):
            rpdo, tpdo1, tpdo2 = drive.node.rpdo[1], drive.node.tpdo[1], drive.node.tpdo[2]
            assert [(v.index, v.length) for v in rpdo.map] == [(0x6040, 16), (0x607A, 32)]
            assert [(v.index, v.length) for v in tpdo1.map] == [(0x6041, 16), (0x6064, 32)]
            assert [(v.index, v.length) for v in tpdo2.map] == [(0x606C, 32)]
            assert (rpdo.cob_id, tpdo1.cob_id, tpdo2.cob_id) == (0x200 + k, 0x180 + k, 0x280 + k)
            assert (rpdo.trans_type, tpdo1.trans_type, tpdo2.trans_type) == (1, 1, 1)
            assert drive.mode == 8
            assert drive.state == "OPERATION ENABLED"
        # One tick: seven RPDO1 (enable operation, target position), then the SYNC.
        assert [m.arbitration_id for m in cyclic] == [*range(0x201, 0x208), 0x080]
        for k, msg in enumerate(cyclic[:7]):
            assert bytes(msg.data) == struct.pack("<Hi", 0x000F, counts[k])
        assert len(cyclic[7].data) == 0
        wait_until("the targets applied", lambda: r.arm.joints[6].target_position == counts[6])
        # A step of 2 degrees on joint 7 takes longer than one period at its velocity limit.
        wait_until(
            "the joints at their targets",
            lambda: np.allclose(r.arm.positions_rad(), target, atol=1e-5),
            1.0,
        )


def test_targets_beyond_a_joint_limit_are_refused() -> None:
    with arm_rig(arm_config()) as r:
        driver = r.driver
        driver.configure()
        driver.activate()
        obs = driver.read(time.monotonic_ns())
        limit = driver.model.limits[1]
        target = obs.positions_rad.copy()
        target[1] = limit + math.radians(0.5)
        before = r.arm.joints[1].target_position
        with pytest.raises(
            DriverOperationError,
            match=r"beyond the joint limits refused: "
            r"node 2 \(joint 2\) 120\.50 deg \(limit \+-120\.0\)",
        ):
            driver.write(JointCommand(target))
        assert driver.state is DriverState.FAULT
        # Nothing was sent: the joint never saw the target, and the arm stands.
        threading.Event().wait(0.05)
        assert r.arm.joints[1].target_position == before
        limit_counts = abs(r.options.joints[1].units().position_counts(float(limit)))
        assert all(abs(t) <= limit_counts for _, t in r.arm.joints[1].applied)
        wait_until("joints at rest", lambda: at_rest(r.arm), 1.0)
        assert np.allclose(r.arm.positions_rad(), obs.positions_rad, atol=1e-3)


def test_encoders_beyond_the_joint_limits_refuse_to_start() -> None:
    config = arm_config()
    joints = list(config.driver_options.joints)
    # The driver believes joint 2's encoder zero is 90 degrees away from where it is.
    wrong = dataclasses.replace(
        joints[1], offset_counts=-round(math.radians(90.0) / joints[1].units().rad_per_count)
    )
    joints[1] = wrong
    options = dataclasses.replace(config.driver_options, joints=tuple(joints))
    with arm_rig(config, driver_options=options) as r:
        with pytest.raises(
            DriverInitializationError,
            match=r"node 2 \(joint 2\): position actual value .* is 146\.24 deg, beyond the "
            r"iiwa14 joint limit of \+-120\.0 deg",
        ):
            r.driver.configure()
        assert at_rest(r.arm)


def test_can_arm_config_errors_name_the_key(tmp_path: Path) -> None:
    config = load_any_config(CAN_ARM_CONFIG)
    assert isinstance(config, ArmConfig)
    assert config.driver == "can_arm"
    assert len(config.driver_options.joints) == 7
    text = CAN_ARM_CONFIG.read_text()
    bad = tmp_path / "bad_can_arm.toml"
    bad.write_text(text.replace("direction = -1", "direction = 2"))
    with pytest.raises(ConfigError, match=r"driver\.can_arm\.joints\[3\]\.direction: expected"):
        load_any_config(bad)
    bad.write_text(text.replace("node_id = 7", "node_id = 6"))
    with pytest.raises(ConfigError, match=r"driver\.can_arm\.joints: expected distinct node ids"):
        load_any_config(bad)


def run_arm(
    r: ArmRig, at_start: Callable[[], None], after_s: float, duration_s: float
) -> tuple[RunResult, list[tuple[EventRecord, int]]]:
    """Run the arm service; ``at_start`` runs ``after_s`` after the loop starts (not dilated:
    the arm moves at its real speed whatever the loop's rate; the fig. 8 run takes about 4 s)
    for ``duration_s`` (dilated on SocketCAN). Returns the result and the events with how many
    writes preceded each."""
    scale = time_scale(r.options.interface)
    events: list[tuple[EventRecord, int]] = []

    def note(event: EventRecord) -> None:
        events.append((event, len(r.driver.sent)))

    with after_loop_start(after_s, at_start, note) as on_event:
        service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=on_event)
        result = service.run(duration_s=duration_s * scale)
    return result, events


def moving_before(sent: list[list[int]], writes: int) -> bool:
    """Whether the arm was on its way in the last few of the first ``writes`` writes (the
    controller may hold for a tick or two near the ball, the more so at a dilated rate)."""
    recent = sent[max(0, writes - 6) : writes]
    return any(a != b for a, b in itertools.pairwise(recent))


def standstill_counts(r: ArmRig) -> list[float]:
    return [r.options.standstill_radps / abs(u.rad_per_count) for u in r.driver._units]


def assert_held_then_disabled_at_standstill(r: ArmRig, held: list[int]) -> None:
    """Every joint stands at ``held`` (what it was commanded last) and was disabled only
    there (its shutdown completes at its next step, once it stands)."""
    wait_until(
        "every joint disabled",
        lambda: all(j.state in ("READY TO SWITCH ON", "SWITCH ON DISABLED") for j in r.arm.joints),
    )
    for drive, target, still in zip(r.arm.joints, held, standstill_counts(r), strict=True):
        assert drive.applied[-1][1] == target
        assert drive.position_counts == target
        assert drive.power_off, "never disabled"
        assert max(v for _, v in drive.power_off) <= still


@pytest.mark.parametrize("interface", BUSES)
def test_a_stop_holds_the_last_commanded_targets_then_disables_at_standstill(
    interface: str,
) -> None:
    # A standstill wait of 5 s (config: 1 s), as in the fig. 8 test: this test is about what
    # the stop holds and that it disables at standstill, not about a loaded machine's delays.
    config = arm_config(standstill_timeout_s=5.0 * time_scale(interface))
    with arm_rig(config, interface) as r:
        stopping: list[Service] = []

        def stop() -> None:  # what SIGINT / SIGTERM do, while the arm moves
            stopping[0].request_stop()

        scale = time_scale(interface)
        # a second after the start, not dilated: the arm moves at its real speed (about 4 s)
        with after_loop_start(1.0, stop) as on_event:
            service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=on_event)
            stopping.append(service)
            result = service.run(duration_s=20.0 * scale)
        assert result.outcome is Outcome.INTERRUPTED, result
        sent = r.driver.sent
        # The stop's hold is the last command, not a reading one or two SYNCs behind it.
        assert sent[-1] == sent[-2]
        assert moving_before(sent, len(sent) - 1)
        wait_until("joints at rest", lambda: at_rest(r.arm), 1.0)
        assert_held_then_disabled_at_standstill(r, sent[-1])
        assert {joint.state for joint in r.arm.joints} == {"READY TO SWITCH ON"}


@pytest.mark.parametrize("interface", BUSES)
def test_when_one_joint_goes_silent_every_joint_holds_its_last_commanded_target(
    interface: str,
) -> None:
    with arm_rig(arm_config(), interface) as r:

        def silence() -> None:
            r.arm.joints[2].tpdo_muted = True  # joint 3's positions stop coming

        result, events = run_arm(r, silence, after_s=1.0, duration_s=2.0)
        faults = [(e, n) for e, n in events if e.kind == "fault"]
        assert faults, [e.kind for e, _ in events]
        assert "stale joint positions" in faults[0][0].detail
        writes_before = faults[0][1]
        sent = r.driver.sent
        last = sent[writes_before - 1]
        assert moving_before(sent, writes_before)
        # From the fault on, every joint is held at its last command: no step back to a
        # reading (0.1 s old for joint 3, a SYNC or two behind for the others).
        assert all(targets == last for targets in sent[writes_before:])
        wait_until("joints at rest", lambda: at_rest(r.arm), 1.0)
        assert_held_then_disabled_at_standstill(r, last)
    assert result.fault is not None


@pytest.mark.parametrize("interface", BUSES)
def test_a_killed_daemon_leaves_every_joint_stopped(interface: str) -> None:
    flaky: list[FlakyBus] = []

    def wrap(bus: can.BusABC) -> can.BusABC:
        flaky.append(FlakyBus(bus))
        return flaky[0]

    scale = time_scale(interface)
    with arm_rig(arm_config(), interface, wrap_bus=wrap) as r:
        driver = r.driver
        driver.configure()
        driver.activate()
        obs = driver.read(time.monotonic_ns())
        # joint 1 on its way at a fifth of its speed limit, one step a tick
        step = 0.2 * float(driver.model.velocity_limits[0]) * 0.01
        target = obs.positions_rad.copy()
        deadline = time.monotonic() + 0.5 * scale
        while time.monotonic() < deadline:
            driver.read(time.monotonic_ns())
            target[0] += step
            driver.write(JointCommand(target.copy()))
            threading.Event().wait(0.01 * scale)
        assert r.arm.joints[0].velocity_counts != 0.0
        flaky[0].die()  # every thread and frame of the master stops at once
        killed = time.monotonic()

        def stopped() -> bool:
            return all(
                j.state != "OPERATION ENABLED" and j.velocity_counts == 0.0 for j in r.arm.joints
            )

        wait_until("every joint stopped", stopped, 10.0)
        elapsed_s = time.monotonic() - killed
        # The last heartbeat up to a period before the kill, the consumer's timeout, the quick
        # stop from a fifth of the joint limit at 0x6085, and a stalled thread.
        decel_radps2 = r.options.quick_stop_decel_radps2
        bound_s = (
            r.options.consumer_timeout_ms / 1000
            + r.options.master_heartbeat_period_s
            + 0.2 * float(driver.model.velocity_limits[0]) / decel_radps2
            + (EmulatedArm.PHYSICS_PERIOD_S + 0.25) * scale
        )
        assert elapsed_s <= bound_s
        assert {j.state for j in r.arm.joints} <= {"QUICK STOP ACTIVE", "SWITCH ON DISABLED"}


@pytest.mark.parametrize("interface", BUSES)
def test_a_joint_drive_slower_than_the_model_is_warned_about_and_never_limited(
    interface: str,
) -> None:
    with arm_rig(arm_config(), interface) as r:
        joint = r.arm.joints[0]
        model_limit = joint.velocity_limit_counts()
        assert model_limit is not None
        limit = round(0.1 * model_limit)  # a tenth of the model's
        joint.set_param(0x607F, 0, limit)
        result, _ = run_arm(r, lambda: None, after_s=0.0, duration_s=1.5)
        sent, periods_s = r.driver.sent, r.driver.periods_s
        warnings = list(r.driver.warnings)
    # Joint 1 moved, each step asking its drive for at most 90 % of its limit over the loop
    # period (a count of rounding), so the drive never limited it for long: no bit-11 fault.
    steps = [abs(b[0] - a[0]) for a, b in itertools.pairwise(sent)]
    assert max(steps) > 0
    share = CanArmDriver.DRIVE_SPEED_SHARE
    assert all(
        step <= share * limit * period + 1
        for step, period in zip(steps, periods_s[1:], strict=True)
    )
    assert result.fault is None, result.fault
    assert any(
        text.startswith(f"node 1 (joint 1): speed limit {limit} increments/s (0x607F / 0x6080)")
        and text.endswith("steps are scaled to it")
        for text in warnings
    ), warnings


# The waits below add up to more than the module's 60 s (the target alone has 60 s, as a
# no-hang bound: a loaded machine stretched a 6 s run to 21 s here, and past 60 s in a full
# run): the test's own limit covers its waits, start-up and shutdown, and the daemon's run
# lasts nearly as long (its 60 s ran out in a full run beside other work: "no state").
@pytest.mark.timeout(180 * TIME_SCALE)
def test_a_faulted_can_arm_is_recovered_over_zenoh_by_cmd_reset() -> None:
    """The daemon's loop with its Zenoh link on loopback (in this process: the emulated drives
    are on python-can's in-process ``virtual`` bus), driven by the client as an operator would:
    a joint's drive faults on the way, ``cmd/reset`` brings the drives back up (the arm stays
    where it stopped), ``cmd/resume`` takes it on to the fig. 8 target."""
    from nfdrive.client import CommandRefusedError

    from .daemon_helpers import free_port, service_thread, wait_for

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = arm_config()
    # This test is about recovery, not stale data (tested above): a reading may come late on a
    # loaded machine over the 20 s this runs, so the stale-data limit is 50 ticks, not 10.
    service_cfg = dataclasses.replace(config.service, max_observation_age_s=0.5)
    config = dataclasses.replace(
        config,
        service=service_cfg,
        zenoh=dataclasses.replace(config.zenoh, listen=(endpoint,)),
    )
    with arm_rig(config) as r:
        events: list[EventRecord] = []
        service = Service(
            r.config, MonotonicClock(), driver=r.driver, zenoh=True, on_event=events.append
        )
        with service_thread(service, endpoint, ARM_DAEMON_RUN_S) as (robot, results):
            wait_for(lambda: robot.state()["mode"] == "moving", 10.0, "the arm on its way")
            r.arm.joints[1].inject_fault()  # joint 2's drive: overcurrent
            wait_for(lambda: robot.state()["lifecycle"] == "fault", 5.0, "the fault")
            status = robot.status()
            assert "node 2" in status["fault"], status
            with pytest.raises(CommandRefusedError, match="send cmd/reset first"):
                robot.resume()
            wait_until("joints at rest", lambda: at_rest(r.arm), 2.0)
            stopped_at = r.arm.positions_rad()
            r.arm.joints[1].clear_fault()  # the cause is gone; the fault is still latched
            reply = robot.reset()
            assert reply["ok"] is True, reply
            wait_for(lambda: robot.state()["lifecycle"] == "active", 5.0, "active after reset")
            assert robot.state()["mode"] == "stopped"
            # The restart moved nothing: the drives hold where the fault stopped them.
            threading.Event().wait(0.3)
            assert np.allclose(r.arm.positions_rad(), stopped_at, atol=1e-3)
            robot.resume()
            # About 5 s at full rate: a no-hang bound for a loaded machine.
            wait_for(lambda: robot.state()["mode"] in ("reached", "fault"), 60.0, "the target")
            assert robot.state()["mode"] == "reached", (robot.status(), [e.kind for e in events])
        truth = r.arm.truth()
    kinds = [event.kind for event in events]
    assert "driver_restarted" in kinds, kinds
    assert kinds.index("fault") < kinds.index("reset") < kinds.index("resume")
    assert results[0].outcome is Outcome.REACHED, results[0]
    assert not truth.collided
    goal = r.driver.suggested_goal()
    assert goal is not None
    flange = forward_kinematics(r.driver.model, truth.positions_rad).position_m
    assert float(np.linalg.norm(flange - goal.position_m)) < 2 * goal.tolerance_m


# The waits below add up to more than the module's 60 s (the target alone has 60 s, as a
# no-hang bound: a loaded machine stretched a 6 s run to 21 s here, and past 60 s in a full
# run): the test's own limit covers its waits, start-up and shutdown.
@pytest.mark.timeout(180 * TIME_SCALE)
def test_an_arm_without_a_goal_starts_idle_holds_its_joints_then_reaches_cmd_goal() -> None:
    """``configs/can_arm.toml`` without a goal: the daemon starts idle and holds every joint
    where the encoders stood (the arm's stop command), ``cmd/resume`` is refused, and a
    ``cmd/goal`` with ``z_m`` takes the flange there."""
    from nfdrive.client import CommandRefusedError

    from .daemon_helpers import free_port, service_thread, wait_for

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = arm_config(goal_m=())
    # As in the recovery test: a reading late on a loaded machine is not this test's subject.
    service_cfg = dataclasses.replace(config.service, max_observation_age_s=0.5)
    config = dataclasses.replace(
        config,
        service=service_cfg,
        zenoh=dataclasses.replace(config.zenoh, enabled=True, listen=(endpoint,)),
    )
    idle_ticks = 50
    goal_m = FIG8_GOAL_M
    with arm_rig(config) as r:
        start = r.arm.positions_rad()
        service = Service(r.config, MonotonicClock(), driver=r.driver, zenoh=True)
        with service_thread(service, endpoint, ARM_DAEMON_RUN_S) as (robot, results):
            status = robot.status()
            assert (status["lifecycle"], status["mode"]) == ("active", "idle"), status
            wait_until("idle ticks", lambda: len(r.driver.sent) >= idle_ticks, 30.0)
            status = robot.status()
            assert (status["mode"], status["goal"]) == ("idle", None), status
            # The state topic names no goal either (its tick record holds the flange's place).
            state = robot.state()
            assert (state["mode"], state["goal"], state["distance_to_goal_m"]) == (
                "idle",
                None,
                None,
            ), state
            # Every write while idle held the same targets: where the joints stood at the start.
            sent = list(r.driver.sent)
            assert all(targets == sent[0] for targets in sent), sent
            # The flange stayed put: one controller step (cruise speed x period) is the least a
            # commanded move would have shifted it.
            period_s = r.config.service.period_ns / 1e9
            step_m = r.config.controller.cruise_speed_mps * period_s
            model = r.driver.model
            moved = forward_kinematics(model, r.arm.positions_rad()).position_m - (
                forward_kinematics(model, start).position_m
            )
            assert float(np.linalg.norm(moved)) < step_m
            with pytest.raises(CommandRefusedError, match="idle: no goal to resume"):
                robot.resume()
            reply = robot.set_goal(goal_m[0], goal_m[1], 0.01, z_m=goal_m[2])
            assert reply["ok"] is True, reply
            # About 5 s at 0.4 m/s: a no-hang bound for a loaded machine.
            wait_for(lambda: robot.status()["mode"] in ("reached", "fault"), 60.0, "the target")
            assert robot.status()["mode"] == "reached", robot.status()
        truth = r.arm.truth()
    assert results[0].reached, results[0]
    assert not truth.collided
    flange = forward_kinematics(r.driver.model, truth.positions_rad).position_m
    assert float(np.linalg.norm(flange - np.asarray(goal_m))) < 2 * 0.01


@pytest.mark.parametrize("interface", BUSES)
def test_a_stop_without_standstill_quick_stops_every_joint_then_ends_disabled(
    interface: str,
) -> None:
    # Standstill that does not come in time, as on a real drive: every joint's max profile
    # velocity 0x607F lowered on the drive itself (its commissioning tool) while the arm moves,
    # to 1.5 times the standstill speed. A CSP drive approaches a target beyond its limit at
    # the limit, bit 11 set (CiA 402; the SOMANET manual's limit, EmulatedDrive._interpolate),
    # so the joints fall behind their commands and still creep towards the held targets when
    # the wait for standstill ends. The quick stop then brakes on 0x6085 quick stop
    # deceleration (the driver's quick_stop_decel_radps2) by option 2 (CiA 402 0x605A) and
    # enters SWITCH ON DISABLED; a shutdown in QUICK STOP ACTIVE is no transition of CiA 402.
    # The wait for standstill not dilated on SocketCAN (1 s, the shipped one), as the arm's
    # creep is not: the joints must not catch up with their targets within it.
    # The stop comes from the loop's own thread, right after a write that left some joint
    # behind its target by more than it creeps in twice the wait: the loop ends after that
    # tick, so the stop holds those targets. (Stopping after a fixed time failed in the
    # emulated machine: the controller had meanwhile held the arm where it stood, a block,
    # and the joints were at standstill when the stop came.) The cruise speed is divided by
    # the time scale as in the fig. 8 test: at full speed and a dilated period one step is
    # more than the clearance kept, and the controller blocks.
    scale = time_scale(interface)
    config = arm_config(cruise_speed_mps=0.4 / scale, standstill_timeout_s=1.0 / scale)
    with arm_rig(config, interface) as r:
        creep_counts = [1.5 * still for still in standstill_counts(r)]
        behind_counts = [2.0 * c * r.options.standstill_timeout_s for c in creep_counts]
        slowed = threading.Event()
        asked: list[float] = []
        stopping: list[Service] = []

        def slow() -> None:
            for joint, creep in zip(r.arm.joints, creep_counts, strict=True):
                joint.set_param(0x607F, 0, math.ceil(creep))
            slowed.set()

        def stop_once_behind() -> None:
            if asked or not slowed.is_set():
                return
            held = r.driver.sent[-1]
            lags = [abs(t - j.position_counts) for t, j in zip(held, r.arm.joints, strict=True)]
            if any(lag > b for lag, b in zip(lags, behind_counts, strict=True)):
                asked.append(time.monotonic())
                stopping[0].request_stop()

        r.driver.after_write = stop_once_behind
        events: list[EventRecord] = []
        with after_loop_start(1.0, slow, events.append) as on_event:
            service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=on_event)
            stopping.append(service)
            result = service.run(duration_s=20.0 * scale)
        assert asked, ("the joints never fell behind their commands", result, events)
        took_s = time.monotonic() - asked[0]
        assert result.outcome is Outcome.INTERRUPTED, result
        joints = r.arm.joints
        # The stop waited for the quick stop: the joints stand and are disabled when it ends
        # (the wait here only for the emulator's thread, which may lag the SDO answer).
        wait_until(
            "every joint at rest and disabled",
            lambda: at_rest(r.arm) and all(j.state == "SWITCH ON DISABLED" for j in joints),
            1.0,
            lambda: (
                [(j.state, j.velocity_counts, j.applied[-1], j.power_off) for j in joints],
                [(e.kind, e.detail) for e in events],
                took_s,
            ),
        )
        # The warning, in the run's events.
        warned = [e.detail for e in events if e.kind == "driver_warning"]
        assert any("not at standstill" in text for text in warned)
        # The master's quick stop reached every joint (its last RPDO), which stood before its
        # power stage went off (at zero, or below the standstill speed the driver disables at:
        # on a loaded machine its SDO read may come during the last ramp step); none was
        # disabled by a shutdown.
        for joint, still in zip(joints, standstill_counts(r), strict=True):
            assert joint.applied[-1][0] == CW_QUICK_STOP
            state, speed_counts = joint.power_off[-1]
            assert state == "SWITCH ON DISABLED"
            assert speed_counts <= still, (speed_counts, still)
            assert all(state == "SWITCH ON DISABLED" for state, _ in joint.power_off)
        # The arm at rest where the quick stop left it: some joint short of its held target.
        held = r.driver.sent[-1]
        assert any(j.position_counts != t for j, t in zip(joints, held, strict=True))
        positions = r.arm.truth().positions_rad.copy()
        threading.Event().wait(0.1)
        assert np.array_equal(r.arm.truth().positions_rad, positions)
        # No ramp (the stop holds at once): the wait, the quick stop's braking from the creep
        # speed, a loop tick for the request (and one of the wait for the quick stop's end),
        # and a stalled thread (doubled: the loop's and the emulator's may stall at once).
        decel = min(float(j.param(0x6085) or 1.0) for j in joints)
        braking_s = max(creep_counts) / decel
        tick_s = 1.0 / r.config.service.rate_hz
        assert took_s >= r.options.standstill_timeout_s
        bound_s = r.options.standstill_timeout_s + braking_s + 2.0 * tick_s
        assert took_s <= bound_s + 2.0 * (0.25 + EmulatedArm.PHYSICS_PERIOD_S) * scale
