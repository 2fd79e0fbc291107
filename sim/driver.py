"""The simulated mobile base: a disk robot on a differential drive in an arena, with a range sensor.

It is a driver like the hardware ones (registered as ``sim``), so the loop, the safety filter
and the controllers run unchanged on it. Time is whatever the loop passes to ``read``: the
robot moves only between reads, by the last command, saturated like a real drive would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from nfdrive.drivers.base import DriverContext, PlanarDriver
from nfdrive.errors import ConfigError, DriverOperationError, DriverStateError
from nfdrive.geometry import integrate_unicycle
from nfdrive.interfaces import (
    Goal2D,
    PlanarObservation,
    Pose2D,
    RobotSpec,
    VelocityCommand,
    WorldGeometry,
    require,
)
from nfdrive.sim.arena import Arena, load_arena
from nfdrive.sim.realism import Actuator, Odometry, RealismConfig, ScanPipeline
from nfdrive.sim.sensor import RangeSensor


def elapsed_s(name: str, last_ns: int, now_ns: int) -> float:
    """The loop time from ``last_ns`` to ``now_ns`` that a simulated backend advances by: time
    going backwards is a fault of its caller."""
    if now_ns < last_ns:
        raise DriverOperationError(
            f"driver {name!r}: time went backwards ({now_ns} < {last_ns} ns)"
        )
    return (now_ns - last_ns) * 1e-9


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Settings of the simulated base: which arena, the sensor, the physics step."""

    #: Arena file (TOML, or BARN JSON with ``arena_index``).
    arena: Path
    arena_index: int | None = None
    #: Seed of the sensor noise; the same seed gives the same run.
    seed: int = 0
    beams: int = 360
    #: Sensor field of view centred on the heading; 360 is a full circle.
    fov_deg: float = 360.0
    range_max_m: float = 50.0
    range_min_m: float = 0.0
    noise_std_m: float = 0.0
    #: Longest step between collision checks; the motion itself is integrated exactly.
    physics_dt_s: float = 0.005
    #: How the base lies like real hardware (:mod:`nfdrive.sim.realism`); all off by default.
    realism: RealismConfig = field(default_factory=RealismConfig)

    def __post_init__(self) -> None:
        require(
            self.arena_index is None or self.arena_index >= 0,
            "arena_index",
            "an integer >= 0",
            self.arena_index,
        )
        require(self.beams >= 1, "beams", "an integer >= 1", self.beams)
        require(0.0 < self.fov_deg <= 360.0, "fov_deg", "a number in (0, 360]", self.fov_deg)
        require(
            0.0 < self.range_max_m < math.inf,
            "range_max_m",
            "a positive finite number",
            self.range_max_m,
        )
        require(
            0.0 <= self.range_min_m < self.range_max_m,
            "range_min_m",
            "a number >= 0 and below range_max_m",
            self.range_min_m,
        )
        require(
            0.0 <= self.noise_std_m < math.inf,
            "noise_std_m",
            "a finite number >= 0",
            self.noise_std_m,
        )
        require(
            0.0 < self.physics_dt_s < math.inf,
            "physics_dt_s",
            "a positive finite number",
            self.physics_dt_s,
        )


def range_sensor(config: SimConfig) -> RangeSensor:
    """The simulated range sensor of ``config`` (as cast: see :func:`scan_pipeline`)."""
    return RangeSensor(
        beams=config.beams,
        fov_rad=math.radians(config.fov_deg),
        range_max_m=config.range_max_m,
        range_min_m=config.range_min_m,
        noise_std_m=config.noise_std_m,
        seed=config.seed,
    )


def scan_pipeline(config: SimConfig, sensor: RangeSensor) -> ScanPipeline:
    """What ``config``'s realism does to the scans of ``sensor`` (nothing by default)."""
    return ScanPipeline(config.realism, config.seed, sensor.angles_rad)


def arena_geometry(arena: Arena) -> WorldGeometry:
    """An arena's obstacles, start and goal, as the logs and figures take them."""
    world = arena.world
    return WorldGeometry(
        name=arena.name,
        circles=world.circles,
        polygons=world.polygons,
        segments=world.segments,
        start=arena.start,
        goal=arena.goal,
    )


class SimPlanarDriver(PlanarDriver):
    """A simulated differential-drive base with a range sensor, in an arena.

    The pose starts at the arena's start. ``write`` stores the command (saturated to the
    robot's speed and turn-rate limits by the base's gate); ``read(now_ns)`` drives the stored
    command from the previous read up to ``now_ns`` (the first read only starts the clock) and
    returns the pose and a scan taken there. When the robot's disk touches an obstacle it stops at
    the contact and stays stopped; every later observation reports ``collided=True``.
    """

    name = "sim"
    Config: ClassVar[type[SimConfig]] = SimConfig

    #: Contact is located to within this distance along the path (m).
    CONTACT_TOLERANCE_M: ClassVar[float] = 1e-6

    def __init__(self, config: SimConfig, robot: RobotSpec, *, arena: Arena | None = None) -> None:
        super().__init__(config, robot)
        self.config: SimConfig = config
        self._arena = arena
        self._pose = arena.start if arena is not None else None
        self._sensor = range_sensor(config)
        # Realism (off by default): what the sensor reports, the base's lag, the pose estimate.
        self._scan_pipeline = scan_pipeline(config, self._sensor)
        self._actuator = Actuator(config.realism.actuation)
        self._odometry: Odometry | None = None
        self._command = VelocityCommand.zero()
        self._last_ns: int | None = None
        self._collided = False

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """Load the arena, so that a missing or broken one is refused before anything starts."""
        load_arena(options.arena, options.arena_index)

    @classmethod
    def options_goal(cls, options: Any) -> Goal2D:
        """The arena's target."""
        return load_arena(options.arena, options.arena_index).goal

    @classmethod
    def describe(cls, options: Any) -> tuple[str, ...]:
        """The arena, the seed and the simulated sensor."""
        arena = load_arena(options.arena, options.arena_index)
        return (
            f"simulated: arena {arena.name} ({options.arena}), seed {options.seed}, a lidar of "
            f"{options.beams} beams over {options.fov_deg:g} deg up to {options.range_max_m:g} m",
        )

    # -- ground truth -------------------------------------------------------------------------
    def suggested_goal(self) -> Goal2D | None:
        """The arena's target."""
        return self.arena.goal

    def world_geometry(self) -> WorldGeometry | None:
        """The arena's obstacles, start and goal."""
        return arena_geometry(self.arena)

    @property
    def seed(self) -> int:
        """The sensor noise's seed."""
        return self.config.seed

    @property
    def arena(self) -> Arena:
        """The arena being crossed (available once configured, or when passed in)."""
        if self._arena is None:
            raise DriverStateError(f"driver {self.name!r}: no arena before configure")
        return self._arena

    @property
    def pose(self) -> Pose2D:
        """The true pose of the robot."""
        if self._pose is None:
            raise DriverStateError(f"driver {self.name!r}: no pose before configure")
        return self._pose

    @property
    def command(self) -> VelocityCommand:
        """The command being executed, after saturation (and latency, when configured)."""
        return self._command

    @property
    def collided(self) -> bool:
        """Whether the robot has touched an obstacle (it then stays where it touched)."""
        return self._collided

    # -- hooks --------------------------------------------------------------------------------
    def _configure(self) -> None:
        if self._arena is None:
            self._arena = load_arena(self.config.arena, self.config.arena_index)
        arena = self._arena
        clearance = arena.world.clearance(arena.start.x_m, arena.start.y_m)
        if clearance < self.robot.radius_m:
            raise ConfigError(
                f"{arena.source}: start: expected room for a robot of radius "
                f"{self.robot.radius_m} m, got {clearance:.3g} m to the nearest obstacle"
            )
        self._pose = arena.start
        self._odometry = Odometry(self.config.realism.odometry, arena.start)

    def _deactivate(self) -> None:
        self._command = VelocityCommand.zero()
        self._actuator.stop()

    def _write(self, command: VelocityCommand) -> None:
        self._command = self._actuator.delay(command)

    def _read(self, now_ns: int) -> PlanarObservation:
        dt_s = 0.0
        if self._last_ns is not None:
            dt_s = elapsed_s(self.name, self._last_ns, now_ns)
            self._advance(dt_s)
        self._last_ns = now_ns
        # The scan is cast from the true pose; the controller sees the odometry's estimate.
        truth = self.pose
        scan = self._scan_pipeline.apply(self._sensor.scan(self.arena.world, truth, now_ns))
        assert self._odometry is not None, "read before configure"
        pose = self._odometry.update(truth, dt_s)
        return PlanarObservation(
            stamp_ns=now_ns, pose=pose, pose_stamp_ns=now_ns, scan=scan, collided=self._collided
        )

    # -- physics ------------------------------------------------------------------------------
    def _advance(self, duration_s: float) -> None:
        """Drive the current command for ``duration_s``, stopping at the first contact (in
        pieces of constant velocity when the base lags)."""
        if self._collided or duration_s <= 0.0:
            return
        for dt_s, velocity in self._actuator.segments(duration_s, self._command):
            if not self._move(dt_s, velocity):
                self._actuator.stop()
                return

    def _move(self, duration_s: float, velocity: VelocityCommand) -> bool:
        """Drive ``velocity`` for ``duration_s``, stopping at the first contact; False then."""
        start = self.pose
        linear, angular = velocity.linear_mps, velocity.angular_radps
        world, radius = self.arena.world, self.robot.radius_m
        # Turning on the spot cannot make a disk touch anything; and a path shorter than the
        # free margin around the start cannot either, which spares most per-step checks.
        path_m = abs(linear) * duration_s
        if linear == 0.0 or world.clearance(start.x_m, start.y_m) - radius > path_m:
            self._pose = integrate_unicycle(start, linear, angular, duration_s)
            return True
        steps = max(1, math.ceil(duration_s / self.config.physics_dt_s))
        free_s = 0.0
        for k in range(1, steps + 1):
            t_s = duration_s * k / steps
            pose = integrate_unicycle(start, linear, angular, t_s)
            if world.collides(pose.x_m, pose.y_m, radius):
                self._pose = self._contact(start, velocity, free_s, t_s)
                self._collided = True
                return False
            free_s = t_s
        self._pose = pose
        return True

    def _contact(
        self, start: Pose2D, velocity: VelocityCommand, free_s: float, hit_s: float
    ) -> Pose2D:
        """The last free pose before contact, by bisection between a free and a hit time."""
        linear, angular = velocity.linear_mps, velocity.angular_radps
        world, radius = self.arena.world, self.robot.radius_m
        while abs(linear) * (hit_s - free_s) > self.CONTACT_TOLERANCE_M:
            mid_s = 0.5 * (free_s + hit_s)
            pose = integrate_unicycle(start, linear, angular, mid_s)
            if world.collides(pose.x_m, pose.y_m, radius):
                hit_s = mid_s
            else:
                free_s = mid_s
        return integrate_unicycle(start, linear, angular, free_s)
