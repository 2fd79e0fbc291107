"""CAN work per tick, and SYNC-to-command latency, on python-can's ``virtual`` bus (or SocketCAN)
against the emulated devices (same process): the differential base at 100 Hz, the 7-joint arm
at 500 Hz.

    python3 tools/bench_can.py [--case base|arm|failsafe|all] [--seconds S] [--arm-rate HZ]
        [--base-rate HZ] [--runs N] [--interface virtual|socketcan] [--channel vcan0]
        [--json PATH]

On a kernel without CAN, ``tools/vcan-vm run -- python3 tools/bench_can.py --interface
socketcan`` runs it on the guest's vcan0 (compare with ``--interface virtual`` in the same guest).

Per tick: CPU time of ``driver.read`` + ``driver.write`` on the loop's thread, and the CPU time
the driver's receive thread spends on that tick's frames (the TPDOs of every drive, heartbeats,
for the base the ring's sweeps), measured with ``time.thread_time_ns``. Latency: from the
driver's SYNC send to the last emulated drive having applied its RPDO target (both in this
process, perf_counter_ns), and from the SYNC send until every drive's TPDO1 is back at the
driver. No controller runs: the base gets a fixed speed with a turn that flips every second, the
arm a small sinusoid around the fig. 8 start on every joint. ``failsafe``: the time a stop from
cruise speed takes and the time from a dead master to every drive standing (see
:func:`run_failsafe`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def stats(name: str, values: Sequence[float]) -> dict[str, float]:
    """Median and p99 of ``values`` (us) under ``name``."""
    array = np.array(values) if values else np.array([math.nan])
    return {
        f"{name}_median_us": float(np.median(array)),
        f"{name}_p99_us": float(np.percentile(array, 99)),
    }


def measure(
    driver: Any,
    emulated: Sequence[Any],
    rate_hz: float,
    seconds: float,
    command: Callable[[int], Any],
) -> dict[str, float]:
    """Run ``read`` + ``write(command(k))`` at ``rate_hz`` on absolute deadlines and time it."""
    cpu_us: list[float] = []
    rx_us: list[float] = []
    apply_us: list[float] = []
    tpdo_us: list[float] = []
    driver.measure_rx_cpu()
    period_ns = round(1e9 / rate_hz)
    next_ns = time.monotonic_ns()
    drives = driver.drives
    for k in range(int(seconds * rate_hz)):
        counters = driver.counters
        rx_before, generation = counters.gate.rx_cpu_ns, counters.syncs + 1
        t0 = time.thread_time_ns()
        driver.read(time.monotonic_ns())
        sync_perf = time.perf_counter_ns()
        driver.write(command(k))
        cpu_us.append((time.thread_time_ns() - t0) / 1e3)
        if all(drive.wait_for_tpdo(generation, 0.05) for drive in drives):
            tpdo_us.append((time.perf_counter_ns() - sync_perf) / 1e3)
        applied = [e.applied_ns for e in emulated]
        if min(applied) > sync_perf:
            apply_us.append((max(applied) - sync_perf) / 1e3)
        next_ns += period_ns
        threading.Event().wait(max(0.0, (next_ns - time.monotonic_ns()) / 1e9))
        rx_us.append((driver.counters.gate.rx_cpu_ns - rx_before) / 1e3)
    out = {"rate_hz": rate_hz, "ticks": float(len(cpu_us))}
    out.update(stats("loop_cpu", cpu_us))
    out.update(stats("rx_cpu", rx_us))
    out.update(stats("sync_to_applied", apply_us))
    out.update(stats("sync_to_tpdos", tpdo_us))
    return out


def run_base(seconds: float, rate_hz: float, interface: str, channel: str) -> dict[str, float]:
    """The differential base (two wheel drives and the ring) at ``rate_hz``."""
    from nfdrive.drivers import registry

    registry.BUILTIN_DRIVERS.setdefault("can_base", ("nfdrive.drivers.can", "CanBaseDriver"))
    from nfdrive.drivers.can import CanBaseDriver
    from nfdrive.interfaces import VelocityCommand
    from nfdrive.runtime.config import load_config
    from nfdrive.sim.arena import load_arena
    from nfdrive.sim.emulators.can_devices import EmulatedBase

    config = load_config(REPO / "configs" / "can_base.toml")
    options = dataclasses.replace(
        config.driver_options, interface=interface, channel=channel or "nfdrive-bench-base"
    )
    base = EmulatedBase(
        options,
        load_arena(REPO / "configs" / "arenas" / "paper_fig2.toml"),
        config.robot.radius_m,
        bus=can.Bus(interface=interface, channel=options.channel),
    ).start()
    driver = CanBaseDriver(options, config.robot)
    try:
        startup = time.perf_counter()
        driver.configure()
        driver.activate()
        startup_s = time.perf_counter() - startup
        result = measure(
            driver,
            (base.left, base.right),
            rate_hz,
            seconds,
            lambda k: VelocityCommand(0.5, 0.2 if k % 200 < 100 else -0.2),
        )
    finally:
        driver.close()
        base.close()
    result["startup_ms"] = startup_s * 1e3
    return result


def run_arm(seconds: float, rate_hz: float, interface: str, channel: str) -> dict[str, float]:
    """The arm (seven joint drives in CSP) at ``rate_hz``."""
    from nfdrive.drivers.can import CanArmDriver
    from nfdrive.interfaces import JointCommand
    from nfdrive.sim.arm import FIGURE8
    from nfdrive.sim.emulators.can_arm import EmulatedArm, load_arm_config

    options = dataclasses.replace(
        load_arm_config(REPO / "configs" / "can_arm.toml"),
        interface=interface,
        channel=channel or "nfdrive-bench-arm",
    )
    start = FIGURE8.start_rad
    arm = EmulatedArm(
        options, start, bus=can.Bus(interface=interface, channel=options.channel)
    ).start()
    driver = CanArmDriver(options)
    amplitude = np.radians(np.full(7, 5.0))

    def command(k: int) -> JointCommand:
        return JointCommand(start + amplitude * math.sin(2.0 * math.pi * 0.25 * k / rate_hz))

    try:
        startup = time.perf_counter()
        driver.configure()
        driver.activate()
        startup_s = time.perf_counter() - startup
        result = measure(driver, arm.joints, rate_hz, seconds, command)
    finally:
        driver.close()
        arm.close()
    result["startup_ms"] = startup_s * 1e3
    return result


def run_failsafe(runs: int, rate_hz: float, interface: str, channel: str) -> dict[str, float]:
    """The shipped base at cruise speed (5 m/s): how long a stop takes (ramp at the braking
    limit, standstill, disable: what SIGTERM waits for), and, with the master's heartbeat and
    every frame of it stopped at once (the daemon killed), how long until every drive stands
    in QUICK STOP ACTIVE or disabled; medians and worst over ``runs``."""
    from nfdrive.drivers.can import CanBaseDriver
    from nfdrive.interfaces import VelocityCommand
    from nfdrive.runtime.config import load_config
    from nfdrive.sim.arena import load_arena
    from nfdrive.sim.emulators.can_devices import EmulatedBase

    config = load_config(REPO / "configs" / "can_base.toml")
    robot = config.robot
    options = dataclasses.replace(
        config.driver_options, interface=interface, channel=channel or "nfdrive-bench-failsafe"
    )
    period_s = 1.0 / rate_hz
    stop_s: list[float] = []
    kill_s: list[float] = []
    for run in range(2 * runs):
        base = EmulatedBase(
            options,
            load_arena(REPO / "configs" / "arenas" / "paper_fig2.toml"),
            robot.radius_m,
            bus=can.Bus(interface=interface, channel=options.channel),
        ).start()
        driver = CanBaseDriver(options, robot)
        per_count = abs(options.right.units().rad_per_count) * options.wheel_radius_m
        try:
            driver.configure()
            driver.activate()
            speed = 0.0
            while abs(base.right.velocity_counts) * per_count < 0.99 * robot.max_linear_mps:
                speed = min(speed + robot.max_linear_accel_mps2 * period_s, robot.max_linear_mps)
                driver.read(time.monotonic_ns())
                driver.write(VelocityCommand(speed, 0.0))
                threading.Event().wait(period_s)
            started = time.perf_counter()
            if run % 2 == 0:
                driver.write(VelocityCommand(0.0, 0.0))  # the service's zero, then close
                driver.deactivate()
                stop_s.append(time.perf_counter() - started)
            else:
                # Killed: the master's heartbeat ends and nothing more is sent (the bench
                # stops the heartbeat task itself; the tests use a bus that dies instead).
                heartbeat = driver._master._heartbeat
                assert heartbeat is not None
                heartbeat.stop()
                while not all(
                    d.state != "OPERATION ENABLED" and d.velocity_counts == 0.0 for d in base.drives
                ):
                    threading.Event().wait(0.001)
                kill_s.append(time.perf_counter() - started)
        finally:
            driver.close()
            base.close()
    timeout_s = options.consumer_timeout_ms / 1000
    return {
        "runs": float(runs),
        "stop_median_ms": 1e3 * float(np.median(stop_s)),
        "stop_max_ms": 1e3 * max(stop_s),
        "stop_ramp_at_limit_ms": 1e3 * robot.max_linear_mps / driver.stop_decel_mps2,
        "kill_median_ms": 1e3 * float(np.median(kill_s)),
        "kill_max_ms": 1e3 * max(kill_s),
        "kill_max_consumer_timeouts": max(kill_s) / timeout_s,
        "kill_max_heartbeat_periods": max(kill_s) / options.master_heartbeat_period_s,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=("base", "arm", "failsafe", "all"), default="all")
    parser.add_argument("--runs", type=int, default=5, help="failsafe: runs of each case")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--arm-rate", type=float, default=500.0, help="the arm's loop rate, Hz")
    parser.add_argument("--base-rate", type=float, default=100.0, help="the base's rate, Hz")
    parser.add_argument("--interface", choices=("virtual", "socketcan"), default="virtual")
    parser.add_argument("--channel", default="", help="socketcan: vcan0 unless given")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    channel = args.channel or ("vcan0" if args.interface == "socketcan" else "")
    results: dict[str, dict[str, float]] = {}
    if args.case in ("base", "all"):
        results["base"] = run_base(args.seconds, args.base_rate, args.interface, channel)
    if args.case in ("arm", "all"):
        results["arm"] = run_arm(args.seconds, args.arm_rate, args.interface, channel)
    if args.case in ("failsafe", "all"):
        results["failsafe"] = run_failsafe(args.runs, args.base_rate, args.interface, channel)
    for case, result in results.items():
        print(case)
        for key, value in result.items():
            print(f"  {key:28s} {value:10.1f}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
