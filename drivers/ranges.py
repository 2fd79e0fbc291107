"""Range sources: a range sensor beside the base driver, and the driver that joins the two.

The usual real set-up of an autopilot rover is pose and actuation from the autopilot (MAVLink)
and ranges from a lidar on the companion computer. A config says so with::

    [driver]
    name = "mavlink"          # pose and actuation
    ranges = "sim_lidar"      # the scan (or part of it) from this range source

    [driver.mavlink]
    ranges = "none"           # the base itself asks for no range messages
    [driver.sim_lidar]        # the source's own options, its Config dataclass
    arena = "arenas/paper_fig2.toml"

A range source is a small plug-in, registered by name like a driver
(:data:`~nfdrive.drivers.registry.BUILTIN_RANGE_SOURCES`, entry-point group
``nfdrive.range_sources``): ``sim_lidar`` (the simulator's ray caster as a lidar,
:mod:`nfdrive.sim.lidar`), ``can_ring`` (the DBC-described CAN range ring on a bus of its own,
:mod:`nfdrive.drivers.can.ring_source`) and any third party's. A source **must** implement
``read(now_ns, pose)``; it **may** implement ``open``, ``close``, ``diagnostics``,
``check_config`` and ``world_geometry``.

:class:`RangeComposedDriver` wraps the base driver: the lifecycle goes to the base (the source
is opened after the base is configured and closed after it), ``read`` takes the base's
observation and puts the source's scan in it (merged with the base's own beams, if any), and
everything else (commands, authority, counters, warnings) is the base's.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from nfdrive.drivers.base import DriverContext, PlanarDriver
from nfdrive.interfaces import (
    Goal2D,
    PlanarObservation,
    Pose2D,
    RangeScan,
    RobotSpec,
    VelocityCommand,
    WorldGeometry,
)


class RangeSource(ABC):
    """A range sensor that is not part of the base driver (see the module docstring)."""

    #: Registry name, set by subclasses.
    name: ClassVar[str] = "abstract"
    #: The options dataclass parsed from ``[driver.<name>]`` (None: the source takes none).
    Config: ClassVar[type[Any] | None] = None

    def __init__(self, config: Any, robot: RobotSpec) -> None:
        self.config = config
        self.robot = robot

    @classmethod  # noqa: B027 - an optional hook
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """Validate the options beyond their types, without touching hardware, at every config
        load (as :meth:`Driver.check_config <nfdrive.drivers.base.Driver.check_config>`);
        raises ConfigError. May be overridden."""

    def open(self) -> None:  # noqa: B027 - an optional hook
        """Start the sensor (bus, threads); raises DriverInitializationError. May be overridden."""

    @abstractmethod
    def read(self, now_ns: int, pose: Pose2D) -> RangeScan:
        """The newest scan, stamped on the loop's clock, angles relative to the heading.

        ``pose`` is the base's newest pose in the world frame: what a simulated sensor casts
        its rays from; a real sensor ignores it. Raises DriverError when the sensor failed."""

    def close(self) -> None:  # noqa: B027 - an optional hook
        """Release the sensor; idempotent. May be overridden."""

    def diagnostics(self) -> dict[str, int | float | str]:
        """Counters of the sensor, for the service's diagnostics; empty by default."""
        return {}

    def world_geometry(self) -> WorldGeometry | None:
        """Ground truth, known only to a simulated sensor; None by default."""
        return None


@runtime_checkable
class TakesExternalRanges(Protocol):
    """A base driver that can leave its scan to a range source (the MAVLink driver)."""

    external_ranges: bool


def merge_scans(own: RangeScan, other: RangeScan) -> RangeScan:
    """One scan of the beams of both: stamped with the older of the two (the safety filter's
    age rule then covers both sensors), sector widths kept."""
    if own.angles_rad.size == 0:
        return other
    if other.angles_rad.size == 0:
        return own
    widths = None
    if own.widths_rad is not None or other.widths_rad is not None:
        widths = np.concatenate([_widths(own), _widths(other)])
        widths.setflags(write=False)
    angles = np.concatenate([own.angles_rad, other.angles_rad])
    ranges = np.concatenate([own.ranges_m, other.ranges_m])
    angles.setflags(write=False)
    ranges.setflags(write=False)
    return RangeScan(
        stamp_ns=min(own.stamp_ns, other.stamp_ns),
        angles_rad=angles,
        ranges_m=ranges,
        range_max_m=max(own.range_max_m, other.range_max_m),
        range_min_m=min(own.range_min_m, other.range_min_m),
        widths_rad=widths,
    )


def _widths(scan: RangeScan) -> Any:
    return scan.widths_rad if scan.widths_rad is not None else np.zeros(scan.angles_rad.size)


class RangeComposedDriver(PlanarDriver):
    """Pose and actuation from ``base``, the scan from ``source`` (see the module docstring).

    Built by the service (:func:`compose`), not by the registry. ``make_base`` builds a fresh
    base driver: a faulted base without a ``reset`` of its own is replaced by one when the
    service restarts the driver.
    """

    def __init__(
        self,
        base: PlanarDriver,
        source: RangeSource,
        make_base: Callable[[], PlanarDriver],
    ) -> None:
        super().__init__(base.config, base.robot)
        self.base = base
        self.source = source
        self._make_base = make_base
        self.name = base.name
        if isinstance(base, TakesExternalRanges):
            base.external_ranges = True

    # -- what the service consults ----------------------------------------------------------
    def authority_lost(self) -> str | None:
        """The base's answer."""
        return self.base.authority_lost()

    def diagnostics(self) -> dict[str, int | float | str]:
        """The base's counters and the source's, prefixed ``<source>.``."""
        out = dict(self.base.diagnostics())
        out.update({f"{self.source.name}.{k}": v for k, v in self.source.diagnostics().items()})
        return out

    def take_warnings(self) -> list[str]:
        """The base's warnings and this driver's own."""
        return self.base.take_warnings() + super().take_warnings()

    def suggested_goal(self) -> Goal2D | None:
        """The base's only: a range sensor brings no goal (a simulated lidar's arena names one,
        but the vehicle under it starts idle, as ``nfdrive check`` says: ``options_goal``)."""
        return self.base.suggested_goal()

    @property
    def seed(self) -> int | None:
        """The base's."""
        return self.base.seed

    def world_geometry(self) -> WorldGeometry | None:
        """The base's ground truth, or else the simulated sensor's."""
        world = self.base.world_geometry()
        return world if world is not None else self.source.world_geometry()

    # -- hooks --------------------------------------------------------------------------------
    def _configure(self) -> None:
        self.base.configure()
        self.source.open()

    def _activate(self) -> None:
        self.base.activate()

    def _deactivate(self) -> None:
        self.base.deactivate()

    def _close(self) -> None:
        try:
            self.base.close()
        finally:
            self.source.close()

    def _reset(self) -> None:
        if self.base.can_reset:
            self.base.reset()
            return
        self.base.close()
        self.base = self._make_base()
        if isinstance(self.base, TakesExternalRanges):
            self.base.external_ranges = True
        self.base.configure()

    def _read(self, now_ns: int) -> PlanarObservation:
        observation = self.base.read(now_ns)
        scan = self.source.read(now_ns, observation.pose)
        return dataclasses.replace(observation, scan=merge_scans(observation.scan, scan))

    def _gate(self, command: VelocityCommand) -> VelocityCommand:
        return command  # the base's own write gates it

    def _write(self, command: VelocityCommand) -> None:
        self.base.write(command)


__all__ = ["RangeComposedDriver", "RangeSource", "TakesExternalRanges", "merge_scans"]
