"""A 7-DOF arm over CAN: seven CiA 402 joint drives in cyclic synchronous position (registered
as ``can_arm``).

One tick, on the loop's thread::

    read(now)   heartbeats, bus state and drive states checked; joint angles from each drive's
                newest TPDO1 (position actual value), in radians through the joint's units
    write(cmd)  joint targets (inside the arm model's limits, else refused) -> RPDO1 of each
                drive (controlword, target position 0x607A), then one SYNC: the drives take the
                targets at that SYNC and answer with TPDO1/TPDO2, which the next read uses

Start-up, SYNC, faults, the fail-safe guards and recovery are those of the base
(:mod:`nfdrive.drivers.can.diffdrive`, shared through
:class:`~nfdrive.drivers.can.driver.CanopenDriver`): the driver configures every drive itself over
SDO (heartbeat producer time, the consumer watching the master's heartbeat, the PDO mapping with
target position 0x607A in RPDO1, RPDO deadline, quick-stop on a lost master, the stop options,
mode 8), walks it to OPERATION ENABLED holding its actual position, and faults with the cause
(and quick-stops all seven joints at once) on a missing heartbeat, an EMCY, a drive leaving
OPERATION ENABLED or at its internal limit (bit 11) for ``limit_fault_s``, error passive or bus
off, a send that fails. The joint angles carry the time of the oldest SYNC among the seven
samples, so a joint whose TPDOs are lost or late ages the reading and the service's stale-data
rule holds the arm.

A stop (``deactivate``, ``close``) holds the last *commanded* targets (never a measurement, which
lags them), waits for standstill (velocity actual below ``standstill_radps`` on every joint, at
most ``standstill_timeout_s``) and only then disables the drives. A joint drive whose speed limit
(0x607F / 0x6080) is below the arm model's joint limit is warned about at start-up, and every
step of the targets is scaled so that no joint is asked to go faster than its drive.

The arm's kinematics, joint limits and link radii come from ``model`` (a name in
:data:`nfdrive.kinematics.ARM_MODELS`); the obstacles are a static model from config, as for the
simulated arm (``spheres`` in groups of 4, ``boxes`` of 6, ``capsules`` of 7, base frame,
metres). There is no configured start: the arm starts where its encoders say, and a reading
beyond the joint limits at start-up (wrong units or offset in the config) refuses to start.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can
import numpy as np

from nfdrive.drivers.base import ArmDriver, ArmScene
from nfdrive.drivers.can.bus import GateCounters
from nfdrive.drivers.can.cia402 import Cia402Drive, DriveMode
from nfdrive.drivers.can.common import CanLinkOptions, DriveConfig
from nfdrive.drivers.can.driver import CanopenDriver
from nfdrive.drivers.can.master import DriveSpec
from nfdrive.errors import DriverInitializationError, DriverOperationError
from nfdrive.interfaces import ArmGoal, ArmObservation, FloatArray, JointCommand, require
from nfdrive.kinematics.arm import JOINTS


@dataclass(frozen=True, slots=True)
class JointConfig(DriveConfig):
    """One joint drive: its node id and its units (counts to radians at the joint)."""


def _default_joints() -> tuple[JointConfig, ...]:
    return tuple(JointConfig(k, gear_ratio=100.0) for k in range(1, JOINTS + 1))


@dataclass(frozen=True, slots=True)
class CanArmConfig(CanLinkOptions, ArmScene):
    """Options of ``[driver.can_arm]`` (see ``configs/can_arm.toml``); the bus, timing and guard
    options are :class:`~nfdrive.drivers.can.common.CanLinkOptions`."""

    channel: str = "nfdrive-arm"
    bitrate: int = 1_000_000
    rpdo_deadline_s: float = 0.1
    #: The arm's kinematics, joint limits and link radii: a name in ``ARM_MODELS``.
    model: str = "iiwa14"
    #: The seven joint drives, base to flange (``[[driver.can_arm.joints]]``).
    joints: tuple[JointConfig, ...] = field(default_factory=_default_joints)
    #: The static obstacle model (base frame, m): as for ``sim_arm``.
    spheres: tuple[float, ...] = ()
    boxes: tuple[float, ...] = ()
    capsules: tuple[float, ...] = ()
    #: A target for the flange the scene brings (3 numbers, m), or none (then ``[goal]``).
    goal_m: tuple[float, ...] = ()
    goal_tolerance_m: float = 0.01
    #: Written to every drive's 0x6085 and 0x6084 (in its increments): how hard a quick stop,
    #: or a disable without a stop first, brakes a joint, rad/s^2 at the joint.
    quick_stop_decel_radps2: float = 20.0
    #: A joint slower than this is at standstill (the stop then disables), rad/s.
    standstill_radps: float = 0.01

    def __post_init__(self) -> None:
        CanLinkOptions.__post_init__(self)
        self.check_scene()
        require(
            len(self.joints) == JOINTS,
            "joints",
            f"{JOINTS} joint drives ([[joints]] tables)",
            len(self.joints),
        )
        ids = [joint.node_id for joint in self.joints]
        require(len(set(ids)) == len(ids), "joints", "distinct node ids", ids)
        self.check_node_ids("joints", ids)
        require(
            len(self.goal_m) in (0, 3), "goal_m", "3 coordinates in metres, or none", self.goal_m
        )
        for name in ("goal_tolerance_m", "quick_stop_decel_radps2", "standstill_radps"):
            value = getattr(self, name)
            require(0.0 < value < math.inf, name, "a positive number", value)


@dataclass(frozen=True, slots=True)
class ArmCounters:
    """Health counters of the CAN arm since ``configure``."""

    gate: GateCounters
    syncs: int
    #: TPDO1 frames received per joint, base to flange.
    tpdo: tuple[int, ...]


class CanArmDriver(CanopenDriver, ArmDriver):
    """The arm over CAN (see the module docstring).

    ``bus``: an open python-can bus to use instead of opening ``interface``/``channel``
    (tests); the driver never shuts down a bus it did not open.
    """

    name = "can_arm"
    Config: ClassVar[type[CanArmConfig]] = CanArmConfig
    MODE = DriveMode.CYCLIC_SYNCHRONOUS_POSITION

    def __init__(self, config: CanArmConfig, *, bus: can.BusABC | None = None) -> None:
        super().__init__(config)
        self.config: CanArmConfig = config
        self.obstacles = config.obstacles
        units = [joint.units() for joint in config.joints]
        self._rad_per_count = np.array([u.rad_per_count for u in units])
        self._offset_counts = np.array([u.offset_counts for u in units], dtype=np.float64)
        self._units = tuple(units)
        self._limits = self.model.limits
        self._start_master(config, bus)
        #: Per joint, the drive's speed limit in increments/s where it is below the model's
        #: joint limit (then steps are scaled to it), else None.
        self._step_limits: list[float | None] = [None] * JOINTS

    # -- what callers may inspect ----------------------------------------------------------------
    @classmethod
    def options_goal(cls, options: Any) -> ArmGoal | None:
        """The configured scene's target, if the config has one (none: it starts idle)."""
        if not options.goal_m:
            return None
        x, y, z = options.goal_m
        return ArmGoal(x, y, z, options.goal_tolerance_m)

    def suggested_goal(self) -> ArmGoal | None:
        """The configured scene's target, if the config has one."""
        return self.options_goal(self.config)

    def joint_name(self, index: int) -> str:
        """The joint's drive, as messages name it (``node 2 (joint 2)``)."""
        return self.drives[index].name

    @property
    def drives(self) -> tuple[Cia402Drive, ...]:
        """The seven joint drives, base to flange (once configured)."""
        return self.all_drives

    @property
    def counters(self) -> ArmCounters:
        """Frames seen and dropped, SYNCs sent, TPDOs received."""
        return ArmCounters(self.gate_counters, self._master.sync.generation, self.tpdo_counts)

    def counts_of(self, positions_rad: FloatArray) -> list[int]:
        """The target position values (increments) of joint angles."""
        return [
            units.position_counts(float(q))
            for units, q in zip(self._units, positions_rad, strict=True)
        ]

    # -- lifecycle hooks -------------------------------------------------------------------------
    def _drive_specs(self) -> list[DriveSpec]:
        config = self.config
        return [
            DriveSpec(
                joint.node_id,
                f"joint {k}",
                units,
                f"driver.can_arm.joints.[{k}].counts_per_rev",
                stop_decel_counts=config.quick_stop_decel_radps2 / abs(units.rad_per_count),
                standstill_counts=config.standstill_radps / abs(units.rad_per_count),
            )
            for k, (joint, units) in enumerate(zip(config.joints, self._units, strict=True), 1)
        ]

    def _after_startup(self) -> None:
        """After the drives' start-up: the quick stop deceleration in joint units, the drives'
        speed limits against the model's, and a check of the encoders: a reading beyond the
        joint limits refuses to start (over SDO)."""
        decel = self.config.quick_stop_decel_radps2
        for k, drive in enumerate(self.drives):
            per_count = abs(self._units[k].rad_per_count)
            drive.set_quick_stop_deceleration(round(decel / per_count))
            limit = drive.velocity_limit_counts
            model_radps = float(self.model.velocity_limits[k])
            # one increment/s of slack: a drive stores its limit as an integer
            slow = limit is not None and limit + 1.0 < model_radps / per_count
            self._step_limits[k] = limit if slow else None
            if slow and limit is not None:
                self._master.warn(
                    f"{drive.name}: speed limit {limit:.0f} increments/s (0x607F / 0x6080), "
                    f"{math.degrees(limit * per_count):.1f} deg/s, below the {self.model.name} "
                    f"joint limit of {math.degrees(model_radps):.1f} deg/s: steps are scaled to it"
                )
            counts = drive.hold_target()
            angle = self._units[k].position_rad(counts)
            limit = float(self._limits[k])
            if abs(angle) > limit + self.LIMIT_SLACK_RAD:
                raise DriverInitializationError(
                    f"{drive.name}: position actual value {counts} is "
                    f"{math.degrees(angle):.2f} deg, beyond the {self.model.name} joint limit of "
                    f"+-{math.degrees(limit):.1f} deg (check counts_per_rev, gear_ratio, "
                    f"direction and offset_counts)"
                )

    # -- cyclic I/O ------------------------------------------------------------------------------
    def _read(self, now_ns: int) -> ArmObservation:
        master = self._master
        now_mono = time.monotonic_ns()  # the clock of the drives' SYNC and heartbeat stamps
        master.check_link(now_mono)
        samples = master.samples(now_mono)
        missing = [d.name for d, s in zip(self.drives, samples, strict=True) if not s.generation]
        if missing:
            raise DriverOperationError(f"{', '.join(missing)}: no position (TPDO1) yet")
        counts = np.array([s.position_counts for s in samples], dtype=np.float64)
        positions = (counts - self._offset_counts) * self._rad_per_count
        sync_ns = min(s.sync_ns for s in samples)
        return ArmObservation(
            stamp_ns=now_ns,
            positions_rad=positions,
            positions_stamp_ns=now_ns - (now_mono - sync_ns),
            obstacles=self.obstacles,
            collided=None,
        )

    def _write(self, command: JointCommand) -> None:
        self._master.cycle(self._within_drive_limits(self.counts_of(command.positions_rad)))

    #: The share of a drive's speed limit a scaled step may ask for: the rest lets a drive that
    #: fell behind by a late SYNC catch up without reaching its limit.
    DRIVE_SPEED_SHARE = 0.9

    def _within_drive_limits(self, counts: list[int]) -> list[int]:
        """The step from the last targets scaled (all joints alike, so the arm keeps its
        path) so that no joint asks its drive for more than DRIVE_SPEED_SHARE of its limit over
        one loop period."""
        if all(limit is None for limit in self._step_limits):
            return counts
        period_s = self._master.period_s * self.DRIVE_SPEED_SHARE
        last = [drive.current_target() for drive in self.drives]
        scale = 1.0
        for new, old, limit in zip(counts, last, self._step_limits, strict=True):
            if limit is not None and abs(new - old) > limit * period_s:
                scale = min(scale, limit * period_s / abs(new - old))
        if scale == 1.0:
            return counts
        return [
            old + math.trunc((new - old) * scale) for new, old in zip(counts, last, strict=True)
        ]


__all__ = ["ArmCounters", "CanArmConfig", "CanArmDriver", "JointConfig"]
