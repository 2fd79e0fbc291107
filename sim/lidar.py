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

Its options are the simulated base's (:class:`~nfdrive.sim.driver.SimConfig`: the arena, the
sensor, the noise and its seed; ``physics_dt_s`` has no use here).
"""

from __future__ import annotations

from typing import Any, ClassVar

from nfdrive.drivers.base import DriverContext
from nfdrive.drivers.ranges import RangeSource
from nfdrive.interfaces import Pose2D, RangeScan, RobotSpec, WorldGeometry
from nfdrive.sim.arena import Arena, load_arena
from nfdrive.sim.driver import SimConfig, arena_geometry, range_sensor


class SimLidar(RangeSource):
    """Ray casting in an arena from the base's pose, stamped when cast (real time)."""

    name = "sim_lidar"
    Config: ClassVar[type[Any] | None] = SimConfig

    def __init__(self, config: SimConfig, robot: RobotSpec) -> None:
        super().__init__(config, robot)
        self._arena: Arena | None = None
        self._sensor = range_sensor(config)
        self.scans = 0

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """Load the arena, so that a missing or broken one is refused before anything starts."""
        load_arena(options.arena, options.arena_index)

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
        return None if self._arena is None else arena_geometry(self._arena)
