"""The CAN base fails safe (issue 13): a killed daemon leaves every drive stopped by its own
heartbeat consumer; a stop ramps within the robot's deceleration limit and disables only at
standstill, and a disable without the ramp still brakes; any failed start-up or reset leaves no
drive energised; optional objects a drive lacks degrade with a warning; units that disagree
with the drive's encoder are refused. Against the emulated drives, which follow CiA 301/402
(``tests/test_can_emulator.py``), on python-can's ``virtual`` bus and, with
``NFDRIVE_TEST_CAN_CHANNEL=vcan0``, on SocketCAN, where the daemon runs as its own process and
is killed with SIGKILL.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from nfdrive.drivers.can import CanBaseConfig, CanBaseDriver
from nfdrive.drivers.can.cia402 import CW_QUICK_STOP
from nfdrive.errors import DriverInitializationError
from nfdrive.interfaces import VelocityCommand
from nfdrive.io.messages import EventRecord
from nfdrive.runtime.clock import MonotonicClock
from nfdrive.runtime.service import Service
from nfdrive.sim.emulators.can_devices import EmulatedBase, EmulatedDrive

from .can_helpers import (  # noqa: F401 - fixtures
    BUSES,
    CAN_BASE_CONFIG,
    REPO,
    TIME_SCALE,
    FlakyBus,
    Rig,
    base_config,
    eds_without,
    fast,
    no_leaked_buses,
    rig,
    time_scale,
    toml_text,
    wait_until,
)

pytestmark = [pytest.mark.timeout(90 * TIME_SCALE), pytest.mark.parametrize("interface", BUSES)]

#: A load-stalled thread's worth of time, s: the allowance every bound below adds once (as the
#: fault tests do).
STALL_S = 0.25


def stopped(drive: EmulatedDrive) -> bool:
    """A drive that stands and is no longer driving: QUICK STOP ACTIVE or disabled."""
    with drive.lock:
        return drive.state != "OPERATION ENABLED" and drive.velocity_counts == 0.0


def run_driver(driver: CanBaseDriver, seconds: float, command: VelocityCommand) -> None:
    """Read and write as the loop does, one tick per 10 ms (the shipped rate), for a while."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        driver.read(time.monotonic_ns())
        driver.write(command)
        threading.Event().wait(0.01)


def wrap(flaky: list[FlakyBus]) -> Callable[[can.BusABC], can.BusABC]:
    """A ``wrap_bus`` for :func:`rig` that puts the driver's bus in a :class:`FlakyBus`."""

    def wrapped(bus: can.BusABC) -> can.BusABC:
        flaky.append(FlakyBus(bus))
        return flaky[0]

    return wrapped


def kill_bound_s(
    drives: list[EmulatedDrive], speed_counts: float, guard_s: float, scale: float
) -> float:
    """Kill to standing: ``guard_s`` until the drives' guard fires, then the quick stop brakes
    at 0x6085 from the speed, a physics step, and one stalled thread."""
    decel = min(float(d.param(0x6085) or 1.0) for d in drives)
    return guard_s + speed_counts / decel + (EmulatedBase.PHYSICS_PERIOD_S + STALL_S) * scale


def consumer_guard_s(options: CanBaseConfig) -> float:
    """The last heartbeat came up to a period before the kill; the consumer times out after
    its time."""
    return options.consumer_timeout_ms / 1000 + options.master_heartbeat_period_s


def daemon_config(r: Rig, tmp_path: Path) -> Path:
    """``configs/can_base.toml`` for a daemon of its own on the rig's SocketCAN channel, with
    the rig's (dilated) timing."""
    table = tomllib.loads(CAN_BASE_CONFIG.read_text(encoding="utf-8"))
    options = {
        field.name: getattr(r.options, field.name)
        for field in dataclasses.fields(r.options)
        if isinstance(getattr(r.options, field.name), int | float | str)
        and field.name in table["driver"]["can_base"]
    }
    table["driver"]["can_base"].update(options)
    goal = r.config.goal  # the paper's: the shipped file has none (it starts idle)
    assert goal is not None
    table["goal"] = {"x_m": goal.x_m, "y_m": goal.y_m, "tolerance_m": goal.tolerance_m}
    table["service"]["rate_hz"] = r.config.service.rate_hz
    table["service"]["max_observation_age_s"] = r.config.service.max_observation_age_s
    path = tmp_path / "can_base_daemon.toml"
    path.write_text(toml_text(table), encoding="utf-8")
    return path


def test_a_killed_daemon_leaves_every_drive_stopped(interface: str, tmp_path: Path) -> None:
    flaky: list[FlakyBus] = []
    in_process = interface == "virtual"
    with rig(base_config(), interface, wrap_bus=wrap(flaky) if in_process else None) as r:
        drives = r.base.drives
        daemon: subprocess.Popen[bytes] | None = None
        try:
            if in_process:
                r.driver.configure()
                r.driver.activate()
                run_driver(r.driver, 0.5 * time_scale(interface), VelocityCommand(1.0, 0.2))
            else:
                # The daemon as its own process, killed as the kernel kills it.
                config = daemon_config(r, tmp_path)
                daemon = subprocess.Popen(
                    [sys.executable, "-m", "nfdrive", "run", str(config), "--no-zenoh"],
                    cwd=REPO,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                )
            wait_until(
                "both wheels turning",
                lambda: all(abs(d.velocity_counts) > 1000 for d in drives),
                30.0,
            )
            speed = max(abs(d.velocity_counts) for d in drives)
            if daemon is not None:
                os.kill(daemon.pid, signal.SIGKILL)
            else:
                flaky[0].die()  # every thread and frame of the master stops at once
            killed = time.monotonic()
            wait_until("every drive stopped", lambda: all(stopped(d) for d in drives), 10.0)
            elapsed_s = time.monotonic() - killed
        finally:
            if daemon is not None:
                daemon.kill()
                daemon.wait(timeout=30 * TIME_SCALE)
                assert daemon.stderr is not None
                daemon.stderr.close()
        timeout_s = r.options.consumer_timeout_ms / 1000
        period_s = r.options.master_heartbeat_period_s
        print(
            f"kill to every drive stopped: {elapsed_s:.3f} s = {elapsed_s / timeout_s:.2f} "
            f"consumer timeouts = {elapsed_s / period_s:.1f} master heartbeat periods"
        )
        scale = time_scale(interface)
        assert elapsed_s <= kill_bound_s(drives, speed, consumer_guard_s(r.options), scale)
        # They stopped by their own guard: the quick stop of 0x6007 after EMCY 0x8130.
        assert {d.state for d in drives} <= {"QUICK STOP ACTIVE", "SWITCH ON DISABLED"}
        assert all(d.power_off and d.power_off[-1][1] == 0.0 for d in drives)


def test_a_stop_ramps_within_the_deceleration_limit_then_disables(interface: str) -> None:
    with rig(fast(base_config()), interface) as r:
        service = Service(r.config, MonotonicClock(), driver=r.driver)
        moving: list[float] = []
        drives = r.base.drives
        units = r.options.right.units()
        wheel_m = abs(units.rad_per_count) * r.options.wheel_radius_m

        def stop_at_speed() -> None:
            wait_until(
                "cruise speed", lambda: abs(drives[1].velocity_counts) * wheel_m > 10.0, 20.0
            )
            moving.append(abs(drives[1].velocity_counts) * wheel_m)
            moving.append(time.monotonic())
            service.request_stop()  # what SIGINT / SIGTERM do

        stopper = threading.Thread(target=stop_at_speed)
        stopper.start()
        result = service.run(duration_s=30.0 * time_scale(interface))
        ended = time.monotonic()
        stopper.join()
        assert result.fault is None
        speed_mps, asked = moving
        wait_until(  # a shutdown completes at the drive's next step, once it stands
            "both drives disabled",
            lambda: all(d.state == "READY TO SWITCH ON" for d in drives),
            1.0,
        )
        # Disabled only at standstill: never while the wheels turned.
        standstill = r.options.standstill_mps / wheel_m
        for drive in drives:
            assert drive.power_off, "never disabled"
            assert max(v for _, v in drive.power_off) <= standstill
            assert drive.state == "READY TO SWITCH ON"
        # The ramp took at least what the limit allows (no jump to zero), and the stop ended
        # within the ramp, the wait for standstill and a stalled thread.
        ramp_s = speed_mps / r.driver.stop_decel_mps2
        took_s = ended - asked
        assert took_s >= 0.5 * ramp_s
        assert took_s <= ramp_s + r.options.standstill_timeout_s + STALL_S * time_scale(interface)
        # The options start-up wrote: a disable without the driver's ramp brakes on 0x6084.
        for drive in drives:
            assert (drive.param(0x605A), drive.param(0x605B), drive.param(0x605C)) == (2, 1, 1)


@pytest.mark.parametrize("quick_stop_option", [2, 6])
def test_a_stop_without_standstill_quick_stops_then_ends_disabled(
    interface: str, quick_stop_option: int
) -> None:
    # Standstill that does not come in time, as on a real drive: its max acceleration 0x60C5
    # (CiA 402; the emulator's CSV follows the target velocity at it, EmulatedDrive.advance)
    # lowered on the drive itself while the robot runs (its commissioning tool, set for a heavy
    # load): the driver never writes 0x60C5, so its ramp to zero is followed at a tenth of the
    # braking limit. The quick stop brakes on its own ramp, 0x6085 quick stop deceleration
    # (Nanotec's PD4-C manual, "Cyclic Synchronous Velocity": 6085h is the braking deceleration
    # when a quick stop is triggered), by 0x605A (CiA 402; the values as Beckhoff's AX8000
    # 605A): option 2, what start-up writes, then enters SWITCH ON DISABLED by itself (where a
    # shutdown would switch it back on: transition 2); option 6, set on the drive too, stays in
    # QUICK STOP ACTIVE, holding, until a disable voltage (transition 12). While it brakes, a
    # shutdown is no transition of QUICK STOP ACTIVE.
    # The wait for standstill not dilated on SocketCAN (1 s, the shipped one): a robot that
    # does not brake runs 8 s further in the emulated machine, out of the arena.
    scale = time_scale(interface)
    with rig(fast(base_config(standstill_timeout_s=1.0 / scale)), interface) as r:
        events: list[EventRecord] = []
        service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=events.append)
        drives = r.base.drives
        units = r.options.right.units()
        wheel_m = abs(units.rad_per_count) * r.options.wheel_radius_m
        slow_counts = 0.1 * r.driver.stop_decel_mps2 / wheel_m
        moving: list[float] = []

        def stop_at_speed() -> None:
            wait_until(
                "cruise speed", lambda: abs(drives[1].velocity_counts) * wheel_m > 10.0, 20.0
            )
            for drive in drives:
                drive.set_param(0x60C5, 0, round(slow_counts))
                drive.set_param(0x605A, 0, quick_stop_option)
            moving.append(max(abs(d.velocity_counts) for d in drives) * wheel_m)
            moving.append(time.monotonic())
            service.request_stop()  # what SIGINT / SIGTERM do

        stopper = threading.Thread(target=stop_at_speed)
        stopper.start()
        result = service.run(duration_s=30.0 * time_scale(interface))
        ended = time.monotonic()
        stopper.join()
        assert result.fault is None
        speed_mps, asked = moving
        # At that deceleration standstill is further away than the wait for it (else this
        # test would not test the quick stop).
        ramp_s = speed_mps / r.driver.stop_decel_mps2
        assert speed_mps / (wheel_m * slow_counts) > ramp_s + r.options.standstill_timeout_s
        quick_stop_s = speed_mps / wheel_m / min(float(d.param(0x6085) or 1.0) for d in drives)
        # The stop waited for the quick stop: the drives stand and are disabled when it ends
        # (the wait here only for the emulator's thread, which may lag the SDO answer).
        wait_until(
            "both drives at rest and disabled",
            lambda: all(
                d.state == "SWITCH ON DISABLED" and d.velocity_counts == 0.0 for d in drives
            ),
            1.0,
        )
        took_s = ended - asked
        # The warning, in the run's events.
        warned = [e.detail for e in events if e.kind == "driver_warning"]
        assert any("not at standstill" in text and "quick stop" in text for text in warned)
        # The master's quick stop reached each drive (its last RPDO, applied at a SYNC): the
        # drive did not stand by the shutdown's slow down ramp or, once the master's heartbeat
        # ended, by its heartbeat consumer.
        # Its power stage went off only at standstill: at zero (option 2 ends by itself) or below
        # the standstill speed the driver disables at (a loaded machine's SDO read came while
        # the last ramp step was still under way: 0.016 m/s against 0.02).
        standstill_counts = r.options.standstill_mps / wheel_m
        for drive in drives:
            assert drive.applied[-1][0] == CW_QUICK_STOP
            state, speed_counts = drive.power_off[-1]
            assert state == "SWITCH ON DISABLED"
            assert speed_counts <= standstill_counts, (speed_counts, standstill_counts)
            assert all(state == "SWITCH ON DISABLED" for state, _ in drive.power_off)
        # The robot at rest: no wheel turns.
        positions = [d.position_counts for d in drives]
        threading.Event().wait(0.1)
        assert [d.position_counts for d in drives] == positions
        # The stop waited for standstill, then took at most the ramp, the wait, the quick
        # stop's braking, a loop tick for the request and one of the wait for the quick stop's
        # end, and a stalled thread (doubled: the loop's and the emulator's may stall at once).
        assert took_s >= r.options.standstill_timeout_s
        tick_s = 1.0 / r.config.service.rate_hz
        bound_s = ramp_s + r.options.standstill_timeout_s + quick_stop_s + 2.0 * tick_s
        assert took_s <= bound_s + 2.0 * (STALL_S + EmulatedBase.PHYSICS_PERIOD_S) * scale


def test_a_disable_that_comes_without_the_ramp_still_brakes(interface: str) -> None:
    with rig(base_config(), interface) as r:
        driver = r.driver
        driver.configure()
        driver.activate()
        run_driver(driver, 0.3 * time_scale(interface), VelocityCommand(2.0, 0.0))
        assert abs(r.base.right.velocity_counts) > 1000
        # A shutdown at speed, as a stack that skipped the ramp would send it.
        for drive in driver.drives:
            drive.disable()
        wait_until("both drives disabled", lambda: all(stopped(d) for d in r.base.drives), 5.0)
        for emulated in r.base.drives:
            assert emulated.power_off[-1] == ("READY TO SWITCH ON", 0.0)  # braked first


def test_a_failed_or_abandoned_start_up_or_reset_leaves_no_drive_energised(interface: str) -> None:
    with rig(base_config(sdo_timeout_s=0.05), interface) as r:
        r.base.right.mute_sdo()  # the left drive is configured first (to SWITCHED ON)
        with pytest.raises(DriverInitializationError, match=r"node 2 \(right wheel\)"):
            r.driver.configure()
        assert r.base.left.state == "SWITCH ON DISABLED"
    with rig(base_config(), interface) as r:
        driver = r.driver
        driver.configure()
        driver.activate()
        r.base.right.inject_fault()
        wait_until("the fault", lambda: driver.fault is not None)
        with pytest.raises(DriverInitializationError, match=r"node 2 \(right wheel\)"):
            driver.reset()  # the cause is still there: the right drive cannot leave FAULT
        assert r.base.left.state == "SWITCH ON DISABLED"
        driver.close()
        assert r.base.left.state == "SWITCH ON DISABLED"
    with rig(base_config(), interface) as r:
        r.driver.configure()  # both drives SWITCHED ON, then the service gives up (no goal...)
        assert {d.state for d in r.base.drives} == {"SWITCHED ON"}
        r.driver.close()
        assert {d.state for d in r.base.drives} == {"SWITCH ON DISABLED"}


def test_optional_objects_a_drive_lacks_are_warnings(interface: str, tmp_path: Path) -> None:
    lacking = eds_without(tmp_path, 0x6007, 0x6502, 0x605B, 0x605C)
    with rig(base_config(), interface, emulator_eds=lacking) as r:
        driver = r.driver
        driver.configure()
        driver.activate()
        text = "\n".join(driver.warnings)
        for node in ("node 1 (left wheel)", "node 2 (right wheel)"):
            assert f"{node}: no 0x6502 supported drive modes" in text
            assert f"{node}: no 0x6007 abort connection option code" in text
            assert f"{node}: no 0x605B shutdown option code, 0x605C disable operation" in text
        run_driver(driver, 0.3 * time_scale(interface), VelocityCommand(1.0, 0.0))
        assert all(abs(d.velocity_counts) > 1000 for d in r.base.drives)


def test_a_drive_without_a_heartbeat_consumer_keeps_its_rpdo_deadline(
    interface: str, tmp_path: Path
) -> None:
    flaky: list[FlakyBus] = []
    lacking = eds_without(tmp_path, 0x1016)
    with rig(base_config(), interface, wrap_bus=wrap(flaky), emulator_eds=lacking) as r:
        for drive in r.base.drives:
            drive.rpdo_deadline_monitoring = True  # one that acts on its RPDO event timer
        driver = r.driver
        driver.configure()
        driver.activate()
        for node in ("node 1 (left wheel)", "node 2 (right wheel)"):
            assert (
                f"{node}: no 0x1016 consumer heartbeat time: the RPDO deadline (0x1400:05) "
                f"is its only guard against a lost master, if it acts on it"
            ) in driver.warnings
        run_driver(driver, 0.3 * time_scale(interface), VelocityCommand(1.0, 0.0))
        assert all(abs(d.velocity_counts) > 1000 for d in r.base.drives)
        speed = max(abs(d.velocity_counts) for d in r.base.drives)
        flaky[0].die()
        killed = time.monotonic()
        # the deadline after the last RPDO (a tick before the kill at most), then the quick stop
        scale = time_scale(interface)
        guard_s = r.options.rpdo_deadline_s + 0.01 * scale
        wait_until("every drive stopped", lambda: all(stopped(d) for d in r.base.drives), 5.0)
        assert time.monotonic() - killed <= kill_bound_s(r.base.drives, speed, guard_s, scale)


def test_an_encoder_resolution_other_than_the_configs_is_refused(interface: str) -> None:
    with rig(base_config(), interface) as r:
        r.base.left.set_param(0x608F, 1, 8192)
        with pytest.raises(
            DriverInitializationError,
            match=r"node 1 \(left wheel\): 0x608F position encoder resolution 8192 increments / "
            r"1 rev: 8192 position units per motor revolution, but "
            r"driver\.can_base\.left\.counts_per_rev is 4096",
        ):
            r.driver.configure()
        assert r.base.left.state == "SWITCH ON DISABLED"
        assert math.isclose(r.base.left.velocity_counts, 0.0)
