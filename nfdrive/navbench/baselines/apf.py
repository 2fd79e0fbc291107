"""An artificial potential field as a benchmark baseline.

Reference: O. Khatib, "Real-time obstacle avoidance for manipulators and mobile robots",
International Journal of Robotics Research 5(1), 1986, pp. 90-98.

As in the paper: the goal attracts with ``F_att = -k_p (x - x_goal)``, with Khatib's velocity
saturation (the attraction is capped at ``k_p d_sat``, so a far goal does not drown the
obstacles); each obstacle repels with the FIRAS function ``U = eta/2 (1/rho - 1/rho_0)^2``
within its range of influence ``rho_0``, i.e. ``F_rep = eta (1/rho - 1/rho_0) / rho^2`` along
the shortest-distance direction, ``rho`` being the distance from the robot's disk to the
obstacle. Khatib sums over obstacle primitives, one closest point each; from a scan, the
primitives are runs of neighbouring beams without a range jump of more than ``split_m``, and
each contributes its closest point. The differential-drive base turns towards the total force
and drives at a speed proportional to its size (full speed at the full attraction), times the
cosine of the heading error. There is no escape from a local minimum: the method's known weakness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nfdrive.control import PlanarOutput
from nfdrive.interfaces import Goal2D, PlanarObservation
from nfdrive.navbench.baselines.common import BaselineController


@dataclass(frozen=True, slots=True)
class ApfParams:
    """Gains of the potential field."""

    k_p: float = 1.0
    #: Beyond this distance to the goal the attraction stays at ``k_p d_sat``, m.
    d_sat_m: float = 1.0
    eta: float = 0.05
    #: rho_0: range of influence of an obstacle, m.
    rho0_m: float = 1.0
    #: A range jump larger than this between neighbouring beams starts a new obstacle, m.
    split_m: float = 0.3
    heading_gain_per_s: float = 2.0
    #: Closest approach used in the force (keeps it finite in contact), m.
    rho_min_m: float = 0.02


class PotentialFieldController(BaselineController[ApfParams]):
    """Khatib's artificial potential field (1986), mode ``apf``."""

    name = "apf"
    Tuning = ApfParams

    def step(
        self, observation: PlanarObservation, goal: Goal2D, distance: float, period_s: float
    ) -> PlanarOutput:
        """One tick: steer along the negative gradient of the potential."""
        q = self.tuning
        pose, scan = observation.pose, observation.scan
        gx, gy = goal.x_m - pose.x_m, goal.y_m - pose.y_m
        scale = q.k_p * min(1.0, q.d_sat_m / distance)
        fx, fy = scale * gx, scale * gy
        order = np.argsort(scan.angles_rad)
        ranges = scan.ranges_m[order]
        angles = scan.angles_rad[order] + pose.yaw_rad
        rho = ranges - self.robot.radius_m
        near = np.isfinite(ranges) & (rho < q.rho0_m)
        if np.any(near):
            # Obstacle primitives: runs of near beams without a jump in range.
            idx = np.flatnonzero(near)
            jump = (np.diff(idx) > 1) | (np.abs(np.diff(ranges[idx])) > q.split_m)
            starts = np.concatenate([[0], np.flatnonzero(jump) + 1])
            closest = np.minimum.reduceat(rho[idx], starts)
            # The beam of each primitive's closest point.
            seg = np.repeat(np.arange(len(starts)), np.diff(np.concatenate([starts, [len(idx)]])))
            is_min = rho[idx] == closest[seg]
            first = np.unique(seg[is_min], return_index=True)[1]
            beams = idx[np.flatnonzero(is_min)[first]]
            r = np.maximum(rho[beams], q.rho_min_m)
            magnitude = q.eta * (1.0 / r - 1.0 / q.rho0_m) / (r * r)
            fx -= float(np.sum(magnitude * np.cos(angles[beams])))
            fy -= float(np.sum(magnitude * np.sin(angles[beams])))
        direction = math.atan2(fy, fx)
        # Full speed at the full (saturated) attraction.
        speed = self.speed_mps * min(1.0, math.hypot(fx, fy) / (q.k_p * q.d_sat_m))
        return self.steer(pose, direction, speed, q.heading_gain_per_s, period_s, distance)
