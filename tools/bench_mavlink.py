"""Benchmark of the MAVLink driver against the emulated autopilot on loopback.

At 50 Hz, with pose and ranges streaming in at 50 Hz and one set-point out per tick:

* loop-side cost: time in ``driver.read`` + ``driver.write`` per tick (median, p99);
* CPU per tick of this whole process (the driver's receive and heartbeat threads included);
* latency from the pose message the tick used (its receive stamp) to the set-point answering it.

The ranges are what each autopilot really streams: DISTANCE_SENSOR (8 proximity sectors, 8
messages per burst) from ArduPilot, OBSTACLE_DISTANCE (one message of 72 sectors) from PX4.

    python tools/bench_mavlink.py [--seconds 10] [--identity ardupilot|px4]
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from nfdrive.drivers.mavlink import AutopilotKind, MavlinkDriver, RangeMessages
from nfdrive.interfaces import VelocityCommand
from nfdrive.runtime.config import load_config, with_driver_options

REPO = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    """A free UDP port on loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def main() -> None:
    """Run the emulator, drive at 50 Hz, print the numbers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--identity", choices=("ardupilot", "px4"), default="ardupilot")
    args = parser.parse_args()
    port = free_udp_port()
    arena = REPO / "configs" / "arenas" / "paper_fig2.toml"
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nfdrive.sim.emulators.autopilot",
            "--port",
            str(port),
            "--control-port",
            str(free_udp_port()),
            "--arena",
            str(arena),
            "--identity",
            args.identity,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert emulator.stdout is not None
        ready, _, _ = select.select([emulator.stdout], [], [], 20.0)
        if not ready or emulator.stdout.readline().strip() != "ready":
            raise SystemExit("the emulated autopilot did not start")
        config = load_config(REPO / "configs" / "mavlink_proximity.toml")
        px4 = args.identity == "px4"
        config = with_driver_options(
            config,
            connection=f"udpin:127.0.0.1:{port}",
            autopilot=AutopilotKind.PX4 if px4 else AutopilotKind.ARDUPILOT,
            ranges=RangeMessages.OBSTACLE_DISTANCE if px4 else RangeMessages.DISTANCE_SENSOR,
        )
        driver = MavlinkDriver(config.driver_options, config.robot)
        driver.configure()
        driver.activate()
        period_ns = 20_000_000
        loop_us: list[float] = []
        latency_ms: list[float] = []
        command = VelocityCommand(1.0, 0.0)
        cpu_start = time.process_time_ns()
        next_ns = time.monotonic_ns()
        end_ns = next_ns + round(args.seconds * 1e9)
        ticks = 0
        while next_ns < end_ns:
            t0 = time.perf_counter_ns()
            now = time.monotonic_ns()
            observation = driver.read(now)
            driver.write(command)
            sent = time.monotonic_ns()
            loop_us.append((time.perf_counter_ns() - t0) / 1e3)
            latency_ms.append((sent - observation.pose_stamp_ns) / 1e6)
            ticks += 1
            next_ns += period_ns
            time.sleep(max(0.0, (next_ns - time.monotonic_ns()) / 1e9))
        cpu_ns = time.process_time_ns() - cpu_start
        driver.close()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
        if emulator.stdout is not None:
            emulator.stdout.close()
    loop = np.array(loop_us)
    lat = np.array(latency_ms)
    print(f"{ticks} ticks at 50 Hz against the emulated {args.identity}")
    print(
        f"loop side (read + write): median {np.median(loop):.1f} us, "
        f"p99 {np.percentile(loop, 99):.1f} us"
    )
    print(f"process CPU per tick (all driver threads): {cpu_ns / ticks / 1e3:.1f} us")
    print(
        f"pose received -> set-point sent: median {np.median(lat):.2f} ms, "
        f"p99 {np.percentile(lat, 99):.2f} ms (includes waiting for the next tick)"
    )


if __name__ == "__main__":
    main()
