"""An emulated 7-DOF arm on a CAN bus: seven emulated CiA 402 drives
(:class:`~nfdrive.sim.emulators.can_devices.EmulatedDrive`, canopen ``LocalNode``\\ s with the
shipped EDS) moving the joints of an arm model among static obstacles.

Each joint drive runs cyclic synchronous position with the joint's velocity limit from the arm
model, plus 10 % headroom, as its max profile velocity (0x607F): a target further than the
drive can go before the next step is approached at that limit (never jumped to), statusword
bit 11 set meanwhile.
Physics runs on its own thread every ``physics_period_s`` and also at every SYNC, just before
the drives sample their actual values for the TPDOs, so the positions a TPDO carries are those
at its SYNC. The emulator knows the truth the driver cannot: the joint angles, the links'
clearance to the obstacles and whether a link touched one (it keeps moving: a real arm would
not stop by itself either; the flag is for tests).

The drives' node ids and units come from the same ``[driver.can_arm]`` table the driver reads,
so both sides match by construction; the start configuration is the emulator's (the driver reads
it from the encoders). In-process (threads, python-can's ``virtual`` bus) or as its own process::

    python -m nfdrive.sim.emulators.can_arm --interface socketcan --channel vcan0 \\
        --config configs/can_arm.toml [--start-deg -18.68 56.24 115.05 72.48 49.83 -80.3 -79.89]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from nfdrive.drivers.can.arm import CanArmConfig
from nfdrive.errors import ConfigError, DriverInitializationError
from nfdrive.interfaces import FloatArray
from nfdrive.kinematics.arm import JOINTS, forward_kinematics
from nfdrive.kinematics.geometry import min_clearance
from nfdrive.resources import config_file
from nfdrive.runtime.config import load_any_config
from nfdrive.sim.arm import FIGURE8
from nfdrive.sim.emulators.can_devices import (
    EmulatedBus,
    EmulatedDrive,
    add_bus_arguments,
    bus_overrides,
    commission,
    run_until_signal,
)


@dataclass(frozen=True, slots=True)
class ArmTruth:
    """The emulated arm's true state."""

    positions_rad: FloatArray
    velocities_radps: FloatArray
    #: Smallest clearance of the links to the obstacles seen so far, m.
    min_clearance_m: float
    collided: bool


class EmulatedArm(EmulatedBus):
    """Seven emulated joint drives on one bus and the arm they move (see the module docstring).

    ``bus`` and ``physics_period_s`` (the joints move at constant speed in between) as for
    :class:`EmulatedBus`. ``start_rad``: the joints' angles at power-up. ``eds``: the drives'
    object dictionary, if not the config's. Each drive is commissioned with the joint's
    encoder resolution (0x608F) and velocity limit (0x607F, max profile velocity).
    """

    #: Time between two clearance checks of the links, s (on the physics thread).
    CLEARANCE_PERIOD_S = 0.01
    #: How fast a joint slows down by itself with its power stage off (friction), rad/s^2.
    COAST_DECEL_RADPS2 = 1.0
    #: The drives' speed limit over the model's joint limit: a drive commissioned at exactly
    #: the speed it is planned to run at could never make up for a late SYNC (it would sit at
    #: its limit, bit 11 set, for as long as the joint runs at full speed).
    DRIVE_HEADROOM = 1.1

    def __init__(
        self,
        config: CanArmConfig,
        start_rad: Sequence[float] | FloatArray,
        *,
        bus: can.BusABC | None = None,
        physics_period_s: float = EmulatedBus.PHYSICS_PERIOD_S,
        eds: Path | None = None,
    ) -> None:
        start = np.asarray(start_rad, dtype=np.float64)
        if start.shape != (JOINTS,) or not bool(np.all(np.isfinite(start))):
            raise ValueError(f"start_rad: expected {JOINTS} finite joint angles, got {start}")
        self.config = config
        self.model = config.arm_model
        self.obstacles = config.obstacles
        super().__init__(config.interface, config.channel, config.bitrate, bus, physics_period_s)
        self._units = [joint.units() for joint in config.joints]
        self.joints: list[EmulatedDrive] = []
        od = eds if eds is not None else config.eds_path
        for joint, units, q, v_max in zip(
            config.joints, self._units, start, self.model.velocity_limits, strict=True
        ):
            drive = EmulatedDrive(self.network, joint.node_id, od, self.lock)
            counts = units.position_counts(float(q))
            drive.position_counts = float(counts)
            drive.target_position = counts
            commission(drive, units, self.COAST_DECEL_RADPS2)
            if drive.param(0x607F) is not None:
                # the joint's velocity limit, with headroom, as the drive's max profile velocity
                limit = self.DRIVE_HEADROOM * float(v_max) / abs(units.rad_per_count)
                drive.set_param(0x607F, 0, math.floor(limit))
            self.joints.append(drive)
        self._rad_per_count = np.array([u.rad_per_count for u in self._units])
        self._offsets = np.array([u.offset_counts for u in self._units], dtype=np.float64)
        self._min_clearance_m = math.inf
        self._collided = False
        self.drives = self.joints

    def _thread_targets(self) -> list[tuple[Callable[[], None], str]]:
        return [(self._physics, "can-arm-physics")]

    # -- truth -----------------------------------------------------------------------------------
    def positions_rad(self) -> FloatArray:
        """The true joint angles."""
        with self.lock:
            counts = np.array([d.position_counts for d in self.joints])
        result: FloatArray = (counts - self._offsets) * self._rad_per_count
        return result

    def truth(self) -> ArmTruth:
        """Joint angles and speeds, the smallest clearance so far, contact."""
        with self.lock:
            counts = np.array([d.position_counts for d in self.joints])
            speeds = np.array([d.velocity_counts for d in self.joints])
            clearance, collided = self._min_clearance_m, self._collided
        return ArmTruth(
            positions_rad=(counts - self._offsets) * self._rad_per_count,
            velocities_radps=speeds * self._rad_per_count,
            min_clearance_m=clearance,
            collided=collided,
        )

    # -- threads ---------------------------------------------------------------------------------
    def _step(self, now_ns: int) -> None:
        """Advance every joint to ``now_ns`` (the caller holds the lock)."""
        dt = (now_ns - self._last_ns) / 1e9
        if dt <= 0.0:
            return
        self._last_ns = now_ns
        for drive in self.joints:
            drive.advance(dt, now_ns)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = time.monotonic_ns()
        with self.lock:
            self._step(now)
            for drive in self.joints:
                drive.on_sync(now)

    def _physics(self) -> None:
        next_check_ns = 0
        check_ns = round(self.CLEARANCE_PERIOD_S * 1e9)
        while not self._stop.wait(self.physics_period_s):
            now = time.monotonic_ns()
            with self.lock:
                self._step(now)
            if now >= next_check_ns:
                next_check_ns = now + check_ns
                self._check_clearance()

    def _check_clearance(self) -> None:
        points = forward_kinematics(self.model, self.positions_rad()).points_m
        clearance = float(min_clearance(self.model, points, self.obstacles))
        with self.lock:
            self._min_clearance_m = min(self._min_clearance_m, clearance)
            self._collided = self._collided or clearance <= 0.0


def load_arm_config(path: Path) -> CanArmConfig:
    """``[driver.can_arm]`` of a service config file, read by the one config loader (the
    daemon's checks, errors naming the file and the key)."""
    config = load_any_config(path)
    options = config.driver_options
    if not isinstance(options, CanArmConfig):
        raise ConfigError(f'{path}: driver.name: expected "can_arm", got {config.driver!r}')
    return options


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulated arm as its own process until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(
        prog="python -m nfdrive.sim.emulators.can_arm", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--config", type=Path, default=config_file("can_arm.toml"))
    add_bus_arguments(parser)
    parser.add_argument(
        "--start-deg",
        type=float,
        nargs=JOINTS,
        default=list(FIGURE8.start_deg),
        help="joint angles at power-up, degrees (default: the fig. 8 start)",
    )
    args = parser.parse_args(argv)
    try:
        config = load_arm_config(args.config)
        config = dataclasses.replace(config, **bus_overrides(args))
        arm = EmulatedArm(config, np.radians(args.start_deg))
    except (ConfigError, DriverInitializationError, ValueError) as exc:
        print(f"can_arm: error: {exc}", file=sys.stderr)
        return 2
    nodes = ", ".join(str(joint.node_id) for joint in config.joints)
    banner = (
        f"emulated arm {config.model} on {config.interface}:{config.channel}: joint drives {nodes}"
    )

    def report() -> str:
        truth = arm.truth()
        angles = " ".join(f"{math.degrees(q):8.2f}" for q in truth.positions_rad)
        return (
            f"joints {angles} deg, clearance {truth.min_clearance_m:.3f} m"
            f"{'  COLLIDED' if truth.collided else ''}"
        )

    return run_until_signal(arm, banner, report)


if __name__ == "__main__":
    sys.exit(main())
