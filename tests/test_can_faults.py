"""Every CAN fault of issue 4, with the service in the loop in real time: the robot stops, the
fault is reported with its cause, nothing crashes (no thread dies, every bus is closed).

Each test starts the robot towards the paper's goal, breaks something about a second in, and
lets the service run on for a while; the emulator's wheels must then stand still. Each runs on
python-can's ``virtual`` bus and, with ``NFDRIVE_TEST_CAN_CHANNEL=vcan0``, on SocketCAN, with
time dilated there by ``TIME_SCALE`` in an emulated machine (see ``can_helpers``).
"""

from __future__ import annotations

import dataclasses
import re
import threading
import time
from collections.abc import Callable

import can
import pytest

from nfdrive.drivers import DriverState
from nfdrive.drivers.can import CanBaseDriver
from nfdrive.drivers.can.cia402 import CW_QUICK_STOP
from nfdrive.errors import DriverInitializationError
from nfdrive.interfaces import VelocityCommand
from nfdrive.io.messages import EventRecord
from nfdrive.runtime.clock import MonotonicClock
from nfdrive.runtime.service import RunResult, Service

from .can_helpers import (  # noqa: F401 - fixtures
    BUSES,
    TIME_SCALE,
    FlakyBus,
    Rig,
    after_loop_start,
    base_config,
    fast,
    no_leaked_buses,
    rig,
    time_scale,
    wait_until,
)

pytestmark = [pytest.mark.timeout(60 * TIME_SCALE), pytest.mark.parametrize("interface", BUSES)]

BREAK_AFTER_S = 1.0


def run_and_break(
    r: Rig, breaker: Callable[[Rig], None], duration_s: float = 2.5
) -> tuple[RunResult, list[tuple[int, EventRecord]], int]:
    """Run the service for ``duration_s``; ``breaker`` runs BREAK_AFTER_S after the loop
    starts (the start event: a slow start-up on a loaded machine must not eat into the motion
    before the break), on a timer (both dilated on SocketCAN). The robot's true speed at the
    break goes to ``r.speed_at_break_mps``.

    Returns the result, the events with their monotonic arrival time, and when it broke.
    """
    scale = time_scale(r.options.interface)
    events: list[tuple[int, EventRecord]] = []
    broke_ns: list[int] = []

    def fire() -> None:
        broke_ns.append(time.monotonic_ns())
        r.speed_at_break_mps = true_speed_mps(r)
        breaker(r)

    def note(event: EventRecord) -> None:
        events.append((time.monotonic_ns(), event))

    with after_loop_start(BREAK_AFTER_S * scale, fire, note) as on_event:
        service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=on_event)
        result = service.run(duration_s=duration_s * scale)
    assert broke_ns, "the fault was never injected"
    return result, events, broke_ns[0]


def true_speed_mps(r: Rig) -> float:
    """The emulated base's true forward speed, from its wheels."""
    left, right = r.base.wheel_speeds_counts()
    ul, ur = r.options.left.units(), r.options.right.units()
    return 0.5 * (left * ul.rad_per_count + right * ur.rad_per_count) * r.options.wheel_radius_m


def fault_event(events: list[tuple[int, EventRecord]]) -> tuple[int, str]:
    faults = [(t, e.detail) for t, e in events if e.kind == "fault"]
    assert faults, f"no fault event in {[e.kind for _, e in events]}"
    return faults[0]


def assert_moving_then_stopped(r: Rig, result: RunResult) -> None:
    """The robot was moving when it broke, and its wheels stand now.

    Moving: at the break at least as fast as one tick at the acceleration limit makes it from
    rest, a * period. The loop's first tick commands motion (the field settles on it) and every
    tick since raised the speed by up to that, so a robot that ran at all passes, whatever the
    load; one that never started (or had stopped) does not. (A guessed bound on the distance
    depended on how many ticks a loaded machine ran before the break: 2.74 m against 3.0 once.)
    """
    period_s = r.config.service.period_ns / 1e9
    one_tick_mps = r.config.robot.max_linear_accel_mps2 * period_s
    assert r.speed_at_break_mps >= one_tick_mps, (r.speed_at_break_mps, result)
    # and at least that fast from the first tick to the break (the drives keep the last
    # speed between ticks however late they come)
    before_break_s = BREAK_AFTER_S * time_scale(r.options.interface) - period_s
    assert result.path_length_m >= one_tick_mps * before_break_s, result
    wait_until("wheels at rest", lambda: r.base.wheel_speeds_counts() == (0.0, 0.0), 1.0)


def test_a_drive_that_stops_heartbeating_is_a_fault_within_three_periods(interface: str) -> None:
    with rig(fast(base_config()), interface) as r:
        result, events, broke_ns = run_and_break(r, lambda r: r.base.left.stop_heartbeat())
        assert_moving_then_stopped(r, result)
    at_ns, detail = fault_event(events)
    assert "node 1 (left wheel): no heartbeat" in detail
    period_s = r.options.heartbeat_period_s
    # The last heartbeat came at most one period before the break; 3 periods later it is a
    # fault, seen at the next tick (10 ms). A shared 2-core machine stalls a thread for tens of
    # milliseconds now and then: the upper bound allows one such stall; the lower bound shows
    # that the driver waits for the missed beats instead of faulting at the first late one.
    assert (at_ns - broke_ns) / 1e9 <= 3 * period_s + 0.25 * time_scale(interface)
    assert (at_ns - broke_ns) / 1e9 >= 2 * period_s
    assert result.fault is not None
    assert "no heartbeat" in result.fault


def test_emcy_is_reported_with_code_and_register_and_the_robot_stops(interface: str) -> None:
    with rig(fast(base_config()), interface) as r:
        result, events, _ = run_and_break(r, lambda r: r.base.right.inject_fault(0x2310, 0x03))
        assert_moving_then_stopped(r, result)
        assert r.driver.fault is not None  # kept after the service closed the driver
    _, detail = fault_event(events)
    assert "node 2 (right wheel): EMCY 0x2310 (Current), error register 0x03" in detail


def test_a_drive_dropping_to_fault_without_emcy_is_a_fault(interface: str) -> None:
    def fault_silently(r: Rig) -> None:
        with r.base.lock:
            r.base.left.state = "FAULT REACTION ACTIVE"

    with rig(fast(base_config()), interface) as r:
        result, events, _ = run_and_break(r, fault_silently)
        assert_moving_then_stopped(r, result)
    _, detail = fault_event(events)
    assert re.search(r"node 1 \(left wheel\): drive left OPERATION ENABLED: FAULT", detail), detail


def test_a_drive_silent_on_sdo_at_start_up_names_node_and_object(interface: str) -> None:
    config = base_config(sdo_timeout_s=0.05)
    with rig(config, interface) as r:
        r.base.right.mute_sdo()
        service = Service(r.config, MonotonicClock(), driver=r.driver)
        started = time.monotonic()
        with pytest.raises(
            DriverInitializationError,
            match=r"node 2 \(right wheel\): SDO 0x1000:00 \(device type\) read: No SDO response",
        ):
            service.run(duration_s=1.0)
        # it gives up: no hang on a silent node
        assert time.monotonic() - started < 10.0 * time_scale(interface)
        assert r.base.wheel_speeds_counts() == (0.0, 0.0)


@pytest.mark.parametrize(
    ("delay_s", "faulted"), [(0.0, True), (0.5, True), (0.003, False)], ids=["lost", "late", "ok"]
)
def test_lost_or_late_tpdos_age_the_pose_and_stop_the_robot(
    delay_s: float, faulted: bool, interface: str
) -> None:
    def spoil(r: Rig) -> None:
        if delay_s == 0.0:
            r.base.left.tpdo_muted = True
        else:
            r.base.left.tpdo_delay_s = delay_s * time_scale(interface)

    with rig(fast(base_config()), interface) as r:
        result, events, _ = run_and_break(r, spoil)
        if faulted:
            assert_moving_then_stopped(r, result)
    if faulted:
        _, detail = fault_event(events)
        assert "stale pose" in detail
    else:
        assert result.fault is None
        assert result.path_length_m > 10.0


def test_malformed_frames_are_counted_and_ignored(interface: str) -> None:
    def garble(r: Rig) -> None:
        net = r.base.network
        for _ in range(5):
            net.send_message(0x181, b"\x37\x02\x00")  # TPDO1 of node 1, 3 bytes instead of 6
            net.send_message(0x123, b"\x01\x02")  # nobody's identifier
            net.send_message(0x310, b"\x00")  # a range ring frame of 1 byte

    with rig(fast(base_config()), interface) as r:
        result, _, _ = run_and_break(r, garble)
        counters = r.driver.counters
    assert result.fault is None
    assert counters.gate.wrong_length == 10
    assert counters.gate.unknown_id == 5
    assert result.path_length_m > 10.0


@pytest.mark.parametrize("how", ["error frame passive", "error frame bus off", "bus state"])
def test_error_passive_or_bus_off_is_a_fault(how: str, interface: str) -> None:
    flaky: list[FlakyBus] = []

    def wrap(bus: can.BusABC) -> can.BusABC:
        flaky.append(FlakyBus(bus))
        return flaky[0]

    def break_bus(r: Rig) -> None:
        if how == "bus state":
            flaky[0].reported_state = can.BusState.PASSIVE
        elif how == "error frame passive":
            frame = can.Message(arbitration_id=0x004, data=bytes([0, 0x10, 0, 0, 0, 0, 0, 0]))
            frame.is_error_frame = True
            emulator_bus = r.base.network.bus
            assert emulator_bus is not None
            emulator_bus.send(frame)
        else:
            frame = can.Message(arbitration_id=0x040, data=bytes(8), is_error_frame=True)
            emulator_bus = r.base.network.bus
            assert emulator_bus is not None
            emulator_bus.send(frame)

    # The stale-data limit is 0.5 s here (shipped: 0.25 s): on a loaded machine a late ring
    # frame faulted the run as "stale" before the break, and the first fault is what this test
    # reads; the stale-data fault has its tests.
    config = fast(base_config())
    config = dataclasses.replace(
        config, service=dataclasses.replace(config.service, max_observation_age_s=0.5)
    )
    with rig(config, interface, wrap_bus=wrap) as r:
        result, events, _ = run_and_break(r, break_bus)
        assert_moving_then_stopped(r, result)
    _, detail = fault_event(events)
    expected = "bus off" if how.endswith("bus off") else "error passive"
    assert expected in detail


def test_a_send_that_times_out_is_a_fault_and_the_drives_stop_by_themselves(
    interface: str,
) -> None:
    flaky: list[FlakyBus] = []

    def wrap(bus: can.BusABC) -> can.BusABC:
        flaky.append(FlakyBus(bus))
        return flaky[0]

    def jam(r: Rig) -> None:
        flaky[0].fail_sends = True

    with rig(fast(base_config()), interface, wrap_bus=wrap) as r:
        result, events, _ = run_and_break(r, jam)
        # Nothing reaches the drives any more: their RPDO deadline (0x1400:05) stops them.
        assert_moving_then_stopped(r, result)
        assert r.base.left.state == "SWITCH ON DISABLED"
    _, detail = fault_event(events)
    assert "CAN send failed" in detail
    assert "Transmit buffer full" in detail


def test_ring_fault_flags_and_a_silent_ring_stop_the_robot(interface: str) -> None:
    with rig(fast(base_config()), interface) as r:
        result, events, _ = run_and_break(r, lambda r: setattr(r.base.ring, "fault_flags", 0x01))
        assert_moving_then_stopped(r, result)
    assert "range ring reports fault flags 0x01" in fault_event(events)[1]
    with rig(fast(base_config()), interface) as r:
        result, events, _ = run_and_break(r, lambda r: setattr(r.base.ring, "muted", True))
        assert_moving_then_stopped(r, result)
    assert "stale scan" in fault_event(events)[1]


def state_of(driver: CanBaseDriver) -> DriverState:
    """The driver's state, read afresh (so that a type checker does not keep a narrowed one)."""
    return driver.state


def test_reset_recovers_an_emcy_fault_without_moving_the_robot(interface: str) -> None:
    with rig(base_config(), interface) as r:
        driver = r.driver
        driver.configure()
        driver.activate()
        driver.read(time.monotonic_ns())
        driver.write(VelocityCommand(1.0, 0.0))
        r.base.left.inject_fault()
        wait_until("the fault", lambda: driver.fault is not None)
        with pytest.raises(DriverInitializationError):  # the cause is still there
            driver.reset()
        assert state_of(driver) is DriverState.FAULT
        r.base.left.clear_fault()
        driver.reset()
        assert state_of(driver) is DriverState.INACTIVE  # reset never enables by itself
        driver.activate()
        assert state_of(driver) is DriverState.ACTIVE
        assert r.base.left.state == "OPERATION ENABLED"
        for _ in range(20):
            driver.read(time.monotonic_ns())
            driver.write(VelocityCommand(0.0, 0.0))
            threading.Event().wait(0.01 * time_scale(interface))
        assert r.base.wheel_speeds_counts() == (0.0, 0.0)
        driver.write(VelocityCommand(1.0, 0.0))
        wait_until("motion after a command", lambda: r.base.wheel_speeds_counts()[1] > 0.0)


def test_a_drive_failing_to_enable_leaves_none_enabled(interface: str) -> None:
    with rig(base_config(sdo_timeout_s=0.05), interface) as r:
        r.driver.configure()
        r.base.right.mute_sdo()  # the left drive enables first, then the right one is silent
        with pytest.raises(DriverInitializationError, match=r"node 2 \(right wheel\)"):
            r.driver.activate()
        r.driver.close()
        # The left drive was enabled before the right one failed: the close quick-stops it.
        wait_until(
            "the left drive out of OPERATION ENABLED",
            lambda: r.base.left.state != "OPERATION ENABLED",
            1.0,
        )


def test_a_quick_stop_that_cannot_reach_one_drive_still_reaches_the_other(interface: str) -> None:
    flaky: list[FlakyBus] = []

    def wrap(bus: can.BusABC) -> can.BusABC:
        flaky.append(FlakyBus(bus))
        return flaky[0]

    with rig(base_config(), interface, wrap_bus=wrap) as r:
        r.driver.configure()
        r.driver.activate()
        flaky[0].fail_ids = {0x201}  # the left drive's RPDO1 cannot go out
        try:
            r.base.left.inject_fault()  # EMCY: the driver quick-stops every drive it can reach
            wait_until("the fault", lambda: r.driver.fault is not None)
            wait_until(
                "the right drive to apply a quick stop",
                lambda: any(cw == CW_QUICK_STOP for cw, _ in r.base.right.applied),
            )
        finally:
            flaky[0].fail_ids.clear()  # the bus recovers: the driver closes as usual


def test_the_drives_speed_limit_is_read_at_start_up_and_commands_clamped_to_it(
    interface: str,
) -> None:
    limit = 20_000  # increments/s: 1.53 m/s at the shipped 0.5 m wheel, far below 5 m/s
    scale = time_scale(interface)
    with rig(base_config(), interface) as r:
        for drive in r.base.drives:
            drive.set_param(0x607F, 0, limit)
        service = Service(r.config, MonotonicClock(), driver=r.driver)
        result = service.run(duration_s=3.0 * scale)
        applied = [target for drive in r.base.drives for _, target in drive.applied]
        warnings = list(r.driver.warnings)
    assert result.fault is None
    # It drove at the drives' limit and never asked for more (the drives never limited it).
    assert max(abs(target) for target in applied) == limit
    assert result.path_length_m > 1.0
    for node in ("node 1 (left wheel)", "node 2 (right wheel)"):
        assert any(
            re.fullmatch(
                rf"{re.escape(node)}: speed limit 20000 increments/s \(0x607F / 0x6080\), "
                r"1\.53 m/s at the wheel, below the 7\.25 m/s the robot's limits may ask: "
                r"commands are clamped to it",
                text,
            )
            for text in warnings
        ), warnings


def test_a_drive_at_its_internal_limit_is_a_warning_then_a_fault(interface: str) -> None:
    def lower_the_limit(r: Rig) -> None:
        # Behind the driver's back: the drive limits, sets bit 11, and falls behind.
        r.base.left.set_param(0x607F, 0, round(0.25 * abs(r.base.left.velocity_counts)))

    with rig(fast(base_config()), interface) as r:
        result, events, broke_ns = run_and_break(r, lower_the_limit)
        assert_moving_then_stopped(r, result)
        warnings = list(r.driver.warnings)
    at_ns, detail = fault_event(events)
    assert re.fullmatch(
        r"driver can_base: node 1 \(left wheel\): internal limit active \(statusword 0x1A37, "
        rf"bit 11\) for {r.options.limit_fault_s} s",
        detail,
    ), detail
    assert any("node 1 (left wheel): internal limit active" in text for text in warnings)
    # It waited for the limit to persist, and faulted once it had: the drive limits at its
    # next step and reports it after the next SYNC, the driver sees it at the next tick (three
    # ticks at most), plus a stalled thread's allowance (0.5 s of the machine's time: in the
    # emulated VM under a loaded host the fault came 0.38 s after three ticks, twice). Counted
    # from the SYNC at which the drive last began to report the limit: a wheel at its limit
    # drops below it whenever the controller asks it for less (a turn on a late tick), and
    # the limit then starts anew, on a real drive as here (once, on a loaded VM: 9.5 s).
    period_s = r.config.service.period_ns / 1e9
    limit_s = r.options.limit_fault_s
    assert limit_s <= (at_ns - broke_ns) / 1e9
    onsets_ns = [t for t in r.base.left.limit_onsets_ns if broke_ns <= t <= at_ns]
    assert onsets_ns, "the drive never reported its internal limit"
    limited_s = (at_ns - onsets_ns[-1]) / 1e9
    assert limit_s <= limited_s <= limit_s + 3 * period_s + 0.5 * time_scale(interface), (
        limited_s,
        len(onsets_ns),
    )
