"""A scan filter in front of a planar controller: what a real lidar stack removes first.

Two rules, each what every 2-D lidar pipeline applies before planning (the footprint and
speckle filters of laser-filter chains):

* **inside the body**: a return nearer than the robot's own radius cannot be an obstacle (the
  disk is free space, or the robot has already touched something); it is dust, rain or a mixed
  pixel, and is dropped;
* **speckle**: a finite return that neither neighbouring beam confirms (within
  ``speckle_tolerance_m``) is an isolated echo and is dropped. A real obstacle within the
  controller's reach spans several beams (a 0.15 m post at 2 m covers 11 beams of 0.375 deg).

Dropped returns of rays read ``inf`` (no return). Scans of sectors (``widths_rad`` set) pass
the body rule only (neighbouring sectors are not the same surface), and a dropped sector reads
``nan``, unknown: a sector that reads ``inf`` says its whole arc is free up to the sensor's
range, and ``plus`` clears its obstacle memory with that (``carve_scans``), so a filter must not
turn "a return I do not believe" into "nothing there". Near an obstacle the nearest of a
sector's noisy beams falls inside the body often (3 cm noise, 13 beams: 4 cm short on average),
and as ``inf`` those drops cleared the obstacle the robot was about to touch (BARN world 129).

For rays, the obstacle memory of ``plus`` keeps every point for its ``memory_s``: one
unfiltered false echo inside the disk blocks the robot's way for that long, which is why the
filter sits in front of it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfdrive.control.wrapped import WrappedController
from nfdrive.interfaces import FloatArray, Goal2D, PlanarObservation, RangeScan, require


@dataclass(frozen=True, slots=True)
class ScanFilterParams:
    """The filter's settings."""

    #: Drop returns nearer than the robot's radius times this (1 is the body's edge).
    body_factor: float = 1.0
    #: A return is kept when a neighbouring beam reads within this of it (m); 0 turns the
    #: speckle rule off.
    speckle_tolerance_m: float = 0.1
    #: Each range becomes the median over itself and this many neighbouring beams on either
    #: side (0: off), as a lidar chain's median filter: range noise shrinks (3 cm to about
    #: 1.6 cm over 5 beams), step edges stay where they are, and a lone dropped beam on a
    #: surface is filled in. Objects narrower than this many beams are lost.
    median_beams: int = 0
    #: Persistence (0: off): a return is kept only when the scan before had one within this
    #: (m) in the same beam or sector or a neighbouring one. A real obstacle is there scan
    #: after scan; a spurious echo is not. It is the one rule that works on sectors too
    #: (their neighbours are not the same surface, so the speckle rule cannot), at the price
    #: of one scan's delay for what comes into view.
    persist_tolerance_m: float = 0.0

    def __post_init__(self) -> None:
        require(0.0 <= self.body_factor <= 2.0, "body_factor", "in [0, 2]", self.body_factor)
        require(
            0.0 <= self.speckle_tolerance_m < math.inf,
            "speckle_tolerance_m",
            "a finite number >= 0",
            self.speckle_tolerance_m,
        )
        require(0 <= self.median_beams <= 10, "median_beams", "in [0, 10]", self.median_beams)
        require(
            0.0 <= self.persist_tolerance_m < math.inf,
            "persist_tolerance_m",
            "a finite number >= 0",
            self.persist_tolerance_m,
        )


def filter_scan(scan: RangeScan, radius_m: float, params: ScanFilterParams) -> RangeScan:
    """``scan`` without returns inside the body and without isolated echoes."""
    ranges: FloatArray = np.array(scan.ranges_m, dtype=np.float64)
    drop = ranges < params.body_factor * radius_m
    rays = _rays(scan)
    if rays and params.speckle_tolerance_m > 0.0 and ranges.size >= 3:
        order = np.argsort(scan.angles_rad, kind="stable")
        r = ranges[order]
        tol = params.speckle_tolerance_m
        with np.errstate(invalid="ignore"):  # inf - inf
            left = np.abs(r - np.roll(r, 1)) <= tol
            right = np.abs(r - np.roll(r, -1)) <= tol
        lonely = np.isfinite(r) & ~(left | right)
        drop[order[lonely]] = True
    if rays and params.median_beams > 0 and ranges.size > 2 * params.median_beams:
        ranges = _median(ranges, scan.angles_rad, params.median_beams)
    elif not np.any(drop):
        return scan
    ranges[drop] = _dropped(scan)
    ranges.setflags(write=False)
    return dataclasses.replace(scan, ranges_m=ranges)


def _median(ranges: FloatArray, angles_rad: FloatArray, half: int) -> FloatArray:
    """The median over ``2 half + 1`` beams neighbouring in angle (the ends padded with their
    own values); ``inf`` counts as the farthest range."""
    order = np.argsort(angles_rad, kind="stable")
    padded = np.pad(ranges[order], half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    out = np.empty_like(ranges)
    out[order] = np.median(windows, axis=1)
    return out


class ScanFilteringController(WrappedController):
    """Any planar controller, fed filtered scans (planner suffix ``+filter`` in the benchmark)."""

    def __init__(self, inner: Any, radius_m: float, params: ScanFilterParams | None = None) -> None:
        super().__init__(inner)
        self.radius_m = radius_m
        self.filter = params if params is not None else ScanFilterParams()
        #: The previous scan's filtered ranges, for the persistence rule.
        self._previous: FloatArray | None = None

    def reset(self) -> None:
        """Reset the inner controller and forget the previous scan."""
        super().reset()
        self._previous = None

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> Any:
        """The inner controller's tick on the filtered scan."""
        scan = filter_scan(observation.scan, self.radius_m, self.filter)
        if self.filter.persist_tolerance_m > 0.0:
            scan = self._persistent(scan)
        if scan is not observation.scan:
            observation = dataclasses.replace(observation, scan=scan)
        return self.inner.update(observation, goal, now_ns, period_s)

    def _persistent(self, scan: RangeScan) -> RangeScan:
        """``scan`` without the returns the scan before did not confirm (every return of the
        first scan, or of one whose beams changed, is kept)."""
        previous, self._previous = self._previous, np.asarray(scan.ranges_m)
        if previous is None or previous.shape != scan.ranges_m.shape:
            return scan
        tol = self.filter.persist_tolerance_m
        order = np.argsort(scan.angles_rad, kind="stable")
        now, before = scan.ranges_m[order], previous[order]
        confirmed = np.zeros(now.size, dtype=bool)
        with np.errstate(invalid="ignore"):  # inf - inf
            for shift in (-1, 0, 1):
                confirmed |= np.abs(now - np.roll(before, shift)) <= tol
        lonely = np.isfinite(now) & ~confirmed
        if not np.any(lonely):
            return scan
        ranges = np.array(scan.ranges_m, dtype=np.float64)
        ranges[order[lonely]] = _dropped(scan)
        ranges.setflags(write=False)
        return dataclasses.replace(scan, ranges_m=ranges)


def _rays(scan: RangeScan) -> bool:
    """Whether ``scan`` is of rays (no reading has a width)."""
    return scan.widths_rad is None or not np.any(scan.widths_rad > 0.0)


def _dropped(scan: RangeScan) -> float:
    """What a dropped reading of ``scan`` reads: ``inf`` for a ray, ``nan`` (unknown) for a
    sector, whose ``inf`` would claim its whole arc free."""
    return math.inf if _rays(scan) else math.nan
