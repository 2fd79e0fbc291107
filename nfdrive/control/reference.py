"""The planar controllers' stimulus as it was before issue 17's second part: the reference.

Kept, unchanged but for names, for two jobs: the tests check the fast code of
:mod:`nfdrive.control.planar` and :mod:`nfdrive.control.planar_plus` against it (the same
stimulus, free travel and field input, bit for bit, tick by tick), and ``nfdrive bench`` times
it beside the fast code, in the same run, for the ratios of ``docs/performance.md``. The
straightforward form: the beams' intervals with ``np.clip`` and temporaries, the free travel as
one ``(n, k)`` test of every direction against every point, the obstacle memory merged by
``np.unique`` over rows, the visited cells looked up one direction at a time. Nothing else
uses it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from nfdrive.control.planar import TWO_PI, PlanarController, PlanarParams
from nfdrive.control.planar_plus import SECTOR_RAY_STEP_RAD, PlanarPlusController, PlusParams
from nfdrive.field import apply_obstacles
from nfdrive.interfaces import FloatArray, PlanarObservation, RobotSpec


def reference_blocked_directions(
    n: int,
    world_angles_rad: FloatArray,
    ranges_m: FloatArray,
    radius_m: float,
    threshold_m: float,
    widths_rad: FloatArray | None = None,
) -> npt.NDArray[np.bool_]:
    """:func:`nfdrive.control.planar.blocked_directions` as it was."""
    close = ranges_m < threshold_m
    d = ranges_m[close]
    if d.size == 0:
        return np.zeros(n, dtype=np.bool_)
    phi = world_angles_rad[close]
    half = np.arcsin(np.clip(radius_m / d, 0.0, 1.0))
    if widths_rad is not None:
        half = np.minimum(half + 0.5 * widths_rad[close], math.pi)
    step = TWO_PI / n
    centre = np.mod(phi, TWO_PI) / step
    width = half / step
    # Indices on the unrolled line [0, 3n): an interval never spans more than n/2 neurons on
    # either side of its centre.
    lo = np.ceil(centre - width - 1e-9).astype(np.int64) + n
    hi = np.floor(centre + width + 1e-9).astype(np.int64) + n
    keep = lo <= hi
    lo, hi = lo[keep], hi[keep]
    size = 3 * n + 1
    marks = np.bincount(lo, minlength=size)[:size] - np.bincount(hi + 1, minlength=size)[:size]
    covered = np.cumsum(marks)
    folded = covered[:n] + covered[n : 2 * n] + covered[2 * n : 3 * n]
    return folded > 0


def reference_free_travel(
    directions: FloatArray,
    points: FloatArray,
    radius_m: float,
    horizon_m: float,
) -> FloatArray:
    """:func:`nfdrive.control.planar_plus.free_travel` as it was (any unit directions)."""
    out = np.full(directions.shape[0], horizon_m)
    if points.shape[0] == 0:
        return out
    dist2 = np.einsum("ij,ij->i", points, points)
    near = dist2 < (horizon_m + radius_m) ** 2
    pts = points[near]
    if pts.shape[0] == 0:
        return out
    along = directions @ pts.T  # (n, k)
    perp2 = dist2[near][None, :] - along * along
    lateral = radius_m * radius_m - perp2
    hit = (lateral > 0.0) & (along > 0.0)
    travel = np.where(hit, along - np.sqrt(np.maximum(lateral, 0.0)), np.inf)
    np.minimum(out, np.maximum(travel.min(axis=1), 0.0), out=out)
    return out


class ReferencePlanarPlusController(PlanarPlusController):
    """The ``plus`` controller with the memories and the free travel as they were, on numpy
    alone (the field too)."""

    def __init__(
        self, params: PlanarParams, robot: RobotSpec, plus: PlusParams | None = None
    ) -> None:
        super().__init__(params, robot, plus)
        self.use_kernels(None)

    def _remember(self, observation: PlanarObservation, now_ns: int) -> FloatArray:
        q = self.plus
        pose = observation.pose
        scan_angles, scan_ranges = observation.scan.rays(SECTOR_RAY_STEP_RAD)
        hit = np.isfinite(scan_ranges)
        angles = scan_angles[hit] + pose.yaw_rad
        ranges = scan_ranges[hit]
        fresh = np.stack(
            [pose.x_m + ranges * np.cos(angles), pose.y_m + ranges * np.sin(angles)], axis=1
        )
        if q.memory_s <= 0.0:
            return fresh
        points = np.vstack([fresh, self._points])
        seen = np.concatenate([np.full(len(fresh), now_ns, dtype=np.int64), self._seen_ns])
        keep = (now_ns - seen <= q.memory_s * 1e9) & (
            np.hypot(points[:, 0] - pose.x_m, points[:, 1] - pose.y_m) <= q.memory_radius_m
        )
        points, seen = points[keep], seen[keep]
        cells = np.floor(points / q.memory_cell_m).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        self._points, self._seen_ns = points[first], seen[first]
        return self._points

    def _visit_penalty(self, x_m: float, y_m: float, period_s: float) -> FloatArray | None:
        q = self.plus
        if q.visit_gain <= 0.0:
            return None
        here = (math.floor(x_m / q.visit_cell_m), math.floor(y_m / q.visit_cell_m))
        self._visits[here] = self._visits.get(here, 0.0) + period_s
        ahead = self.codebook * q.visit_lookahead_m
        ix = np.floor((x_m + ahead[:, 0]) / q.visit_cell_m).astype(np.int64)
        iy = np.floor((y_m + ahead[:, 1]) / q.visit_cell_m).astype(np.int64)
        spent = np.array(
            [self._visits.get((int(a), int(b)), 0.0) for a, b in zip(ix, iy, strict=True)]
        )
        penalty: FloatArray = q.visit_gain * spent / (spent + q.visit_half_s)
        return penalty

    def _fill_stimulus(
        self, observation: PlanarObservation, distance_m: float, now_ns: int, period_s: float
    ) -> None:
        p, q = self.params, self.plus
        pose = observation.pose
        distance = distance_m
        penalty = self._visit_penalty(pose.x_m, pose.y_m, period_s)
        if penalty is not None:
            np.maximum(self._target - penalty, 0.0, out=self._target)
        points = self._remember(observation, now_ns)
        relative = points - np.array([pose.x_m, pose.y_m])
        radius = self.robot.radius_m + p.inflation_m
        free = reference_free_travel(self.codebook, relative, radius, q.horizon_m)
        self.free_m = free
        reach = max(min(q.horizon_m, distance), q.stop_distance_m + 1e-6)
        grade = np.clip((free - q.stop_distance_m) / (reach - q.stop_distance_m), 0.0, 1.0)
        if q.grade_power != 1.0:
            grade **= q.grade_power
        if q.narrow_weight > 0.0:
            bare = reference_free_travel(
                self.codebook,
                relative,
                self.robot.radius_m + q.narrow_margin_m,
                q.horizon_m,
            )
            bare_grade = np.clip((bare - q.stop_distance_m) / (reach - q.stop_distance_m), 0, 1)
            if q.grade_power != 1.0:
                bare_grade **= q.grade_power
            np.maximum(grade, q.narrow_weight * bare_grade, out=grade)
            free = bare
        np.multiply(self._target, grade, out=self._stimulus)
        self._stimulus[free <= q.stop_distance_m] = p.obstacle_level
        self._brake_free = free


class ReferencePlanarController(PlanarController):
    """The paper's controller with the beams' intervals as they were, on numpy alone."""

    def __init__(self, params: PlanarParams, robot: RobotSpec) -> None:
        super().__init__(params, robot)
        self.use_kernels(None)

    def _fill_stimulus(
        self, observation: PlanarObservation, distance_m: float, now_ns: int, period_s: float
    ) -> None:
        del now_ns, period_s
        p = self.params
        scan = observation.scan
        blocked = reference_blocked_directions(
            p.neurons,
            scan.angles_rad + observation.pose.yaw_rad,
            scan.ranges_m,
            self.robot.radius_m + p.inflation_m,
            min(distance_m, scan.range_max_m),
            scan.widths_rad,
        )
        apply_obstacles(self._target, blocked, p.obstacle_level, out=self._stimulus)


__all__ = [
    "ReferencePlanarController",
    "ReferencePlanarPlusController",
    "reference_blocked_directions",
    "reference_free_travel",
]
