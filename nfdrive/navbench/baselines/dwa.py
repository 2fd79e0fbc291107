"""The Dynamic Window Approach (DWA) as a benchmark baseline.

Reference: D. Fox, W. Burgard, S. Thrun, "The dynamic window approach to collision avoidance",
IEEE Robotics & Automation Magazine 4(1), 1997, pp. 23-33.

As in the paper: the search space is the circular trajectories ``(v, w)``; it is reduced to
the *admissible* velocities, on which the robot can stop before the closest obstacle on the
curve (``v <= sqrt(2 dist(v, w) v_b)``, ``|w| <= sqrt(2 dist(v, w) w_b)``), and to the
*dynamic window* of velocities reachable within the next interval under the acceleration
limits. Among them it maximises

    G(v, w) = sigma(alpha heading(v, w) + beta dist(v, w) + gamma velocity(v, w))

with the paper's weights ``alpha = 2``, ``beta = 0.2``, ``gamma = 0.2``; ``heading`` is
``180 - theta`` (the target's angle relative to the heading at the pose reached after the next
interval and a full brake), ``dist`` the distance along the curve to the first contact of the
robot's disk (capped), ``velocity`` the forward speed; each term is normalised to [0, 1] over
the window, and ``sigma`` smooths the weighted sum over neighbouring velocities (a 3 x 3 mean
here). Obstacles are the current scan's hits. The controller is "stuck" (mode COLLAPSED) when
no velocity of the window is admissible; it then brakes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nfdrive.control import PlanarMode, PlanarOutput
from nfdrive.interfaces import FloatArray, Goal2D, PlanarObservation, VelocityCommand
from nfdrive.navbench.baselines.common import BaselineController, scan_points


@dataclass(frozen=True, slots=True)
class DwaParams:
    """Weights and resolution of the DWA."""

    alpha: float = 2.0
    beta: float = 0.2
    gamma: float = 0.2
    #: The interval the dynamic window spans (the paper's 0.25 s cycle), s.
    interval_s: float = 0.25
    #: Samples of the window in v and in w.
    v_samples: int = 7
    w_samples: int = 21
    #: ``dist`` beyond this counts as free (normalisation cap), m.
    dist_cap_m: float = 2.0
    #: Scan hits are merged on a grid of this size before the search (cost), m.
    cell_m: float = 0.05
    #: Added to the robot's radius for contact, m.
    inflation_m: float = 0.05


def arc_free_distance(
    v: FloatArray, w: FloatArray, points: FloatArray, radius_m: float, cap_m: float
) -> FloatArray:
    """Distance along each circular trajectory ``(v, w)`` (flat arrays, robot frame: x ahead)
    until a disk of ``radius_m`` touches one of ``points``, capped at ``cap_m``.

    Turning in place (``v = 0``) never touches anything: ``cap_m``.
    """
    out = np.full(v.shape, cap_m)
    if points.shape[0] == 0:
        return out
    px = points[None, :, 0]
    py = points[None, :, 1]
    r2 = radius_m * radius_m
    moving = v > 1e-9
    straight = moving & (np.abs(w) < 1e-6)
    if np.any(straight):
        along = np.broadcast_to(px, (int(straight.sum()), points.shape[0]))
        lateral = r2 - py * py
        hit = (lateral > 0.0) & (along > 0.0)
        s = np.where(hit, along - np.sqrt(np.maximum(lateral, 0.0)), np.inf)
        out[straight] = np.minimum(cap_m, np.maximum(s.min(axis=1), 0.0))
    curved = moving & ~straight
    if np.any(curved):
        rho = (v[curved] / w[curved])[:, None]  # signed: > 0 turns left, centre at (0, rho)
        arho = np.abs(rho)
        dx = px
        dy = py - rho
        dc = np.hypot(dx, dy)
        # Angle of the robot and of each point around the centre, measured in the direction
        # of travel (counter-clockwise for rho > 0).
        sign = np.sign(rho)
        start = np.arctan2(-rho, np.zeros_like(rho))
        psi = np.arctan2(dy, dx)
        ahead = np.mod(sign * (psi - start), 2.0 * math.pi)
        cos_d = (arho * arho + dc * dc - r2) / np.maximum(2.0 * arho * dc, 1e-12)
        touch = np.abs(cos_d) <= 1.0
        delta = np.arccos(np.clip(cos_d, -1.0, 1.0))
        # A point inside the disk now (already touching) stops the robot when it lies ahead on
        # the curve; one behind it is left behind.
        inside = (px * px + py * py) < r2
        s = np.where(touch & ~inside, np.maximum(ahead - delta, 0.0) * arho, np.inf)
        s = np.where(inside & (ahead < math.pi), 0.0, s)
        out[curved] = np.minimum(cap_m, s.min(axis=1))
    return out


class DwaController(BaselineController[DwaParams]):
    """The Dynamic Window Approach (Fox, Burgard, Thrun 1997), mode ``dwa``."""

    name = "dwa"
    Tuning = DwaParams

    def step(
        self, observation: PlanarObservation, goal: Goal2D, distance: float, period_s: float
    ) -> PlanarOutput:
        """One tick: the best admissible velocity of the dynamic window."""
        d, r = self.tuning, self.robot
        pose = observation.pose
        last = self._limiter.last
        dv = r.max_linear_accel_mps2 * d.interval_s
        dw = r.max_angular_accel_radps2 * d.interval_s
        v_axis = np.linspace(
            max(0.0, last.linear_mps - dv), min(self.speed_mps, last.linear_mps + dv), d.v_samples
        )
        w_axis = np.linspace(
            max(-r.max_angular_radps, last.angular_radps - dw),
            min(r.max_angular_radps, last.angular_radps + dw),
            d.w_samples,
        )
        v, w = (a.ravel() for a in np.meshgrid(v_axis, w_axis, indexing="ij"))
        points = scan_points(observation, d.dist_cap_m + r.radius_m + d.inflation_m)
        if len(points):
            cells = np.unique(np.round(points / d.cell_m).astype(np.int64), axis=0)
            points = (cells * d.cell_m).astype(np.float64)
        dist = arc_free_distance(v, w, points, r.radius_m + d.inflation_m, d.dist_cap_m)
        admissible = (v <= np.sqrt(2.0 * dist * r.max_linear_accel_mps2) + 1e-9) & (
            np.abs(w) <= np.sqrt(2.0 * dist * r.max_angular_accel_radps2) + 1e-9
        )
        # Heading at the pose after the interval and a full brake, same curvature.
        brake_s = v / r.max_linear_accel_mps2
        travel = v * d.interval_s + 0.5 * v * brake_s
        turn = w * d.interval_s + 0.5 * w * brake_s
        with np.errstate(divide="ignore", invalid="ignore"):
            chord_x = np.where(np.abs(w) > 1e-6, v / w * np.sin(turn), travel)
            chord_y = np.where(np.abs(w) > 1e-6, v / w * (1.0 - np.cos(turn)), 0.0)
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        x = pose.x_m + c * chord_x - s * chord_y
        y = pose.y_m + s * chord_x + c * chord_y
        theta = np.arctan2(goal.y_m - y, goal.x_m - x) - (pose.yaw_rad + turn)
        theta = np.abs(np.mod(theta + math.pi, 2.0 * math.pi) - math.pi)
        heading = math.pi - theta
        velocity = v

        if not np.any(admissible):
            return self.output(
                VelocityCommand(0.0, 0.0), PlanarMode.COLLAPSED, period_s, distance, math.nan
            )

        def normalised(term: FloatArray) -> FloatArray:
            lo, hi = float(term[admissible].min()), float(term[admissible].max())
            if hi - lo < 1e-12:
                return np.ones_like(term) if hi > 0.0 else np.zeros_like(term)
            return (term - lo) / (hi - lo)

        score = (
            d.alpha * normalised(heading)
            + d.beta * normalised(dist)
            + d.gamma * normalised(velocity)
        )
        score = np.where(admissible, score, np.nan).reshape(d.v_samples, d.w_samples)
        smooth = _nanmean3(score)
        smooth[np.isnan(score)] = -np.inf
        best = int(np.argmax(smooth))
        command = VelocityCommand(float(v[best]), float(w[best]))
        return self.output(command, PlanarMode.MOVING, period_s, distance, pose.yaw_rad)


def _nanmean3(grid: FloatArray) -> FloatArray:
    """The mean over each cell's 3 x 3 neighbourhood, ignoring NaN (inadmissible) cells."""
    valid = np.isfinite(grid)
    values = np.where(valid, grid, 0.0)
    total = np.zeros_like(values)
    count = np.zeros_like(values)
    padded_v = np.pad(values, 1)
    padded_c = np.pad(valid.astype(np.float64), 1)
    rows, cols = grid.shape
    for i in range(3):
        for j in range(3):
            total += padded_v[i : i + rows, j : j + cols]
            count += padded_c[i : i + rows, j : j + cols]
    out: FloatArray = np.where(count > 0.0, total / np.maximum(count, 1.0), np.nan)
    return out
