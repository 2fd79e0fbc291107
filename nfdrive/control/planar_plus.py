"""An opt-in extension of the planar controller, shown by ``nfdrive bench nav`` (issue 7).

The paper's controller (``nfdrive.control.planar``, mode ``paper``) blocks every direction
whose beam hits anything nearer than the goal, all with the same ``s''``. In the BARN worlds
that blocks every forward direction from the start (the whole obstacle field lies between the
robot and the goal), so the robot turns in place or leaves the way it came. The extension keeps
the principle (one Amari field over the movement directions selects where to go; the same
kernel, readout and differential-drive mapping) and changes what the stimulus says:

* **free travel instead of a threshold** (a better configuration-space mapping): for every
  neuron's direction, how far the robot's disk (radius plus ``inflation_m``) can travel in a
  straight line before it touches an obstacle point, up to ``horizon_m`` (or the goal, if
  nearer);
* **a graded obstacle stimulus**: the target term of eq. 6 is scaled by the share of the
  horizon that is free, ``g = clip((L - stop) / (min(horizon, goal) - stop), 0, 1)``, and a
  direction with less than ``stop_distance_m`` of free travel gets ``s''`` as in eq. 7;
* **a memory of obstacle points** in the world frame (the last ``memory_s`` seconds within
  ``memory_radius_m``), so that a sensor narrower than 360 degrees still blocks what it saw
  and no longer sees;
* **a memory of visited places** (``visit_gain``): the target term of a direction leading to
  where the robot has already spent time is lowered, so a peak that keeps the robot in a
  dead end fades and the field selects a way out;
* **narrow gaps** (``narrow_weight``): a gap the inflated disk does not fit through but the bare
  robot (plus ``narrow_margin_m``) does keeps a share of its stimulus instead of being a wall,
  so the field takes it when nothing better is left;
* **braking by free travel**: the forward speed never exceeds what stops the robot within the
  free travel along its heading at ``brake_decel_mps2``.

Every addition is a parameter of :class:`PlusParams`; the defaults are the ones the benchmark
supports (``docs/benchmark.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nfdrive.control.planar import (
    PlanarController,
    PlanarParams,
)
from nfdrive.interfaces import (
    FloatArray,
    PlanarObservation,
    RobotSpec,
    require,
)

#: Sectors (beams with a width) are spread into rays this far apart for the obstacle memory.
SECTOR_RAY_STEP_RAD = math.radians(1.0)


@dataclass(frozen=True, slots=True)
class PlusParams:
    """What the extension adds to :class:`PlanarParams`."""

    #: Free travel beyond this counts as fully free, m.
    horizon_m: float = 2.0
    #: A direction with less free travel than this is blocked (``s''``), m.
    stop_distance_m: float = 0.05
    #: Exponent of the graded term: ``s' g**grade_power`` (1: linear in free travel).
    grade_power: float = 1.0
    #: How long obstacle points are remembered after they were last seen (0: no memory), s.
    memory_s: float = 30.0
    #: Points farther than this from the robot are forgotten, m.
    memory_radius_m: float = 4.0
    #: Grid on which remembered points are merged, m.
    memory_cell_m: float = 0.05
    #: Weight of the visited-places memory (0: off).
    visit_gain: float = 2.0
    #: Cell size of the visited-places memory, m.
    visit_cell_m: float = 0.5
    #: How far ahead a direction is looked up in the visited-places memory, m.
    visit_lookahead_m: float = 0.75
    #: Time in a cell at which its penalty is half of ``visit_gain``, s.
    visit_half_s: float = 2.0
    #: Deceleration the speed limit by free travel assumes, m/s^2 (0: off).
    brake_decel_mps2: float = 1.0
    #: Weight of gaps that only the bare robot (radius plus ``narrow_margin_m``, without the
    #: controller's ``inflation_m``) fits through: such a direction's graded term is at least
    #: this share of its bare-robot grade (0: off, gaps narrower than the inflated disk are
    #: walls).
    narrow_weight: float = 0.5
    #: The margin left in a narrow gap, m.
    narrow_margin_m: float = 0.01

    def __post_init__(self) -> None:
        require(self.horizon_m > 0.0, "horizon_m", "a positive distance", self.horizon_m)
        require(
            0.0 <= self.stop_distance_m < self.horizon_m,
            "stop_distance_m",
            "a distance in [0, horizon_m)",
            self.stop_distance_m,
        )
        require(self.grade_power > 0.0, "grade_power", "a positive number", self.grade_power)
        require(self.memory_s >= 0.0, "memory_s", "a time >= 0", self.memory_s)
        require(self.memory_radius_m > 0.0, "memory_radius_m", "> 0", self.memory_radius_m)
        require(self.memory_cell_m > 0.0, "memory_cell_m", "> 0", self.memory_cell_m)
        require(self.visit_gain >= 0.0, "visit_gain", "a number >= 0", self.visit_gain)
        require(self.visit_cell_m > 0.0, "visit_cell_m", "> 0", self.visit_cell_m)
        require(self.visit_lookahead_m >= 0.0, "visit_lookahead_m", ">= 0", self.visit_lookahead_m)
        require(self.visit_half_s > 0.0, "visit_half_s", "> 0", self.visit_half_s)
        require(self.brake_decel_mps2 >= 0.0, "brake_decel_mps2", ">= 0", self.brake_decel_mps2)
        weight = self.narrow_weight
        require(0.0 <= weight <= 1.0, "narrow_weight", "a share in [0, 1]", weight)
        require(self.narrow_margin_m >= 0.0, "narrow_margin_m", ">= 0", self.narrow_margin_m)


def free_travel(
    directions: FloatArray,
    points: FloatArray,
    radius_m: float,
    horizon_m: float,
) -> FloatArray:
    """Per unit direction, how far a disk of ``radius_m`` at the origin travels before it
    touches one of ``points`` (``(k, 2)``, relative to the disk's centre), capped at
    ``horizon_m``. A point already inside the disk stops every direction that approaches it."""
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


class PlanarPlusController(PlanarController):
    """The planar controller with the extensions of :class:`PlusParams` (mode ``plus``).

    ``params`` (the paper's parameters: field, gains, limits) keep their meaning; ``plus``
    holds the additions. Plugs into :class:`~nfdrive.runtime.service.Service` in place of its
    ``controller`` (see ``nfdrive.navbench``).
    """

    def __init__(
        self, params: PlanarParams, robot: RobotSpec, plus: PlusParams | None = None
    ) -> None:
        super().__init__(params, robot)
        self.plus = plus if plus is not None else PlusParams()
        self._points = np.zeros((0, 2))
        self._seen_ns = np.zeros(0, dtype=np.int64)
        self._visits: dict[tuple[int, int], float] = {}
        self.free_m = np.full(params.neurons, self.plus.horizon_m)
        self._brake_free = self.free_m

    def reset(self) -> None:
        """Forget the peak, the last command and both memories."""
        super().reset()
        self._points = np.zeros((0, 2))
        self._seen_ns = np.zeros(0, dtype=np.int64)
        self._visits.clear()

    def _remember(self, observation: PlanarObservation, now_ns: int) -> FloatArray:
        """World-frame obstacle points: this scan's hits merged with the remembered ones."""
        q = self.plus
        pose = observation.pose
        # A sector of a coarse sensor stands for the arc of points it may hold.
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
        # One point per grid cell, the newest (fresh points come first, np.unique keeps the
        # first occurrence).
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
        """The graded stimulus from the free travel, with both memories."""
        p, q = self.params, self.plus
        pose = observation.pose
        distance = distance_m
        penalty = self._visit_penalty(pose.x_m, pose.y_m, period_s)
        if penalty is not None:
            np.maximum(self._target - penalty, 0.0, out=self._target)
        points = self._remember(observation, now_ns)
        relative = points - np.array([pose.x_m, pose.y_m])
        radius = self.robot.radius_m + p.inflation_m
        free = free_travel(self.codebook, relative, radius, q.horizon_m)
        self.free_m = free
        reach = max(min(q.horizon_m, distance), q.stop_distance_m + 1e-6)
        grade = np.clip((free - q.stop_distance_m) / (reach - q.stop_distance_m), 0.0, 1.0)
        if q.grade_power != 1.0:
            grade **= q.grade_power
        if q.narrow_weight > 0.0:
            bare = free_travel(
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

    def _limit_speed(self, yaw_rad: float, speed_mps: float) -> float:
        """Never faster than what stops within the free travel straight ahead."""
        q = self.plus
        if q.brake_decel_mps2 <= 0.0:
            return speed_mps
        n = self.params.neurons
        ahead = round(yaw_rad / (2.0 * math.pi) * n) % n
        room = max(0.0, float(self._brake_free[ahead]) - q.stop_distance_m)
        return min(speed_mps, math.sqrt(2.0 * q.brake_decel_mps2 * room))
