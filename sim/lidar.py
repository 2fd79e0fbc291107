"""The simulator's ray caster as a lidar beside a base driver (range source ``sim_lidar``).

A companion computer's lidar sees the world from where the vehicle really is. Here the world is
an arena file and "where the vehicle is" is the base driver's pose (for the MAVLink driver: the
autopilot's LOCAL_POSITION_NED and ATTITUDE, which the emulated autopilot computes from the same
arena), so pose and ranges come from two devices over two paths, as on a real rover::

    [driver]
    name = "mavlink"
    ranges = "sim_lidar"
    [driver.sim_lidar]
    arena = "arenas/paper_fig2.toml"
    beams = 360
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from nfdrive.drivers.ranges import RangeSource
from nfdrive.interfaces import Pose2D, RangeScan, RobotSpec, WorldGeometry, require
from nfdrive.sim.arena import Arena, load_arena
from nfdrive.sim.sensor import RangeSensor


@dataclass(frozen=True, slots=True)
class SimLidarConfig:
    """Options of ``[driver.sim_lidar]``: the arena the lidar sees, and the sensor."""

    arena: Path
    arena_index: int | None = None
    beams: int = 360
    fov_deg: float = 360.0
    range_max_m: float = 50.0
    range_min_m: float = 0.0
    noise_std_m: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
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
        require(self.noise_std_m >= 0.0, "noise_std_m", "a number >= 0", self.noise_std_m)


class SimLidar(RangeSource):
    """Ray casting in an arena from the base's pose, stamped when cast (real time)."""

    name = "sim_lidar"
    Config: ClassVar[type[Any] | None] = SimLidarConfig

    def __init__(self, config: SimLidarConfig, robot: RobotSpec) -> None:
        super().__init__(config, robot)
        self._arena: Arena | None = None
        self._sensor = RangeSensor(
            beams=config.beams,
            fov_rad=math.radians(config.fov_deg),
            range_max_m=config.range_max_m,
            range_min_m=config.range_min_m,
            noise_std_m=config.noise_std_m,
            seed=config.seed,
        )
        self.scans = 0

    @classmethod
    def check_config(cls, config: Any) -> None:
        """Load the arena, so that ``nfdrive check`` finds a missing or broken one."""
        load_arena(config.arena, config.arena_index)

    def open(self) -> None:
        """Load the arena."""
        self._arena = load_arena(self.config.arena, self.config.arena_index)

    def read(self, now_ns: int, pose: Pose2D) -> RangeScan:
        """One sweep from ``pose``, stamped ``now_ns`` (the cast happens now)."""
        assert self._arena is not None, "read before open"
        self.scans += 1
        return self._sensor.scan(self._arena.world, pose, now_ns)

    def diagnostics(self) -> dict[str, int | float | str]:
        """Scans cast."""
        return {"scans": self.scans}

    def world_geometry(self) -> WorldGeometry | None:
        """The arena's obstacles, start and goal (for the log's scene)."""
        arena = self._arena
        if arena is None:
            return None
        world = arena.world
        return WorldGeometry(
            arena.name, world.circles, world.polygons, world.segments, arena.start, arena.goal
        )
