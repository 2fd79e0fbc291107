"""VFH+ as a benchmark baseline.

Reference: I. Ulrich, J. Borenstein, "VFH+: Reliable obstacle avoidance for fast mobile
robots", Proc. IEEE ICRA 1998, pp. 1572-1577.

The four stages of the paper, on a histogram grid built from the current scan (each cell hit
by a beam has certainty 1; the paper accumulates sonar readings into the grid, a laser scan
gives the occupied cells directly):

1. primary polar histogram over sectors of ``alpha = 5`` degrees: every occupied cell of the
   active window (radius ``d_max``) adds ``m = c^2 (a - b d^2)`` (with ``a - b d_max^2 = 1``)
   to every sector within the enlargement angle ``asin(r_rs / d)`` of its direction (the
   robot radius plus a safety distance);
2. binary polar histogram with the hysteresis thresholds ``tau_low`` and ``tau_high``;
3. masked polar histogram: directions that the robot's turning circles (radius
   ``v / w_max`` on each side) cannot reach past a cell are blocked;
4. selection: free valleys give candidates (the target direction if inside a valley; the
   borders plus ``s_max / 2`` sectors for a wide valley, the middle of a narrow one), and the
   candidate of least cost ``mu1 D(c, target) + mu2 D(c, heading) + mu3 D(c, previous)``
   with the paper's goal-oriented weights ``mu1 = 5, mu2 = 2, mu3 = 2`` and ``s_max = 16``.

Speed as in the VFH papers: ``v = v_max (1 - min(H_c, h_m) / h_m)`` for the chosen
direction's primary value, and turning in place beyond 90 degrees of heading error.
No free valley means stuck (mode COLLAPSED): the robot stops and turns towards the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nfdrive.control import PlanarMode, PlanarOutput, PlanarParams
from nfdrive.geometry import wrap_angle
from nfdrive.interfaces import Goal2D, PlanarObservation, RobotSpec, VelocityCommand
from nfdrive.navbench.baselines.common import BaselineController, scan_points


@dataclass(frozen=True, slots=True)
class VfhParams:
    """VFH+ constants (the paper's where it gives them)."""

    sector_deg: float = 5.0
    #: Histogram grid cell, m.
    cell_m: float = 0.1
    #: Radius of the active window, m.
    window_m: float = 2.0
    #: Safety distance added to the robot radius (``r_rs = r_r + d_s``), m.
    safety_m: float = 0.1
    #: b of the magnitude; a follows from ``a - b d_max^2 = 1``.
    b: float = 1.0
    tau_low: float = 1.0
    tau_high: float = 2.0
    s_max: int = 16
    mu1: float = 5.0
    mu2: float = 2.0
    mu3: float = 2.0
    #: h_m: primary value at which the speed falls to zero.
    h_m: float = 6.0
    heading_gain_per_s: float = 2.0


class VfhPlusController(BaselineController[VfhParams]):
    """VFH+ (Ulrich, Borenstein 1998), mode ``vfh``."""

    name = "vfh"
    Tuning = VfhParams

    def __init__(
        self,
        params: PlanarParams,
        robot: RobotSpec,
        speed_mps: float,
        tuning: VfhParams | None = None,
    ) -> None:
        super().__init__(params, robot, speed_mps, tuning)
        self.sectors = round(360.0 / self.tuning.sector_deg)
        self._binary = np.zeros(self.sectors, dtype=np.bool_)
        self._previous: int | None = None

    def reset(self) -> None:
        """Forget the hysteresis and the previous direction."""
        super().reset()
        self._binary[:] = False
        self._previous = None

    def step(
        self, observation: PlanarObservation, goal: Goal2D, distance: float, period_s: float
    ) -> PlanarOutput:
        """One tick of the four stages."""
        q, n = self.tuning, self.sectors
        pose = observation.pose
        gx, gy = goal.x_m - pose.x_m, goal.y_m - pose.y_m
        alpha = 2.0 * math.pi / n
        r_rs = self.robot.radius_m + q.safety_m
        # The histogram grid: occupied cells of the active window, world-frame sector angles.
        local = scan_points(observation, q.window_m)
        cells = np.unique(np.floor(local / q.cell_m).astype(np.int64), axis=0)
        centres = (cells + 0.5) * q.cell_m
        d = np.hypot(centres[:, 0], centres[:, 1])
        keep = (d <= q.window_m) & (d > 1e-6)
        centres, d = centres[keep], d[keep]
        beta = np.arctan2(centres[:, 1], centres[:, 0]) + pose.yaw_rad
        a = 1.0 + q.b * q.window_m**2
        magnitude = a - q.b * d * d  # c = 1
        gamma = np.arcsin(np.clip(r_rs / np.maximum(d, r_rs), 0.0, 1.0))
        # Stage 1: add each cell's magnitude to every sector within its enlargement angle.
        primary = np.zeros(n)
        sector_angles = np.arange(n) * alpha
        if len(d):
            diff = np.abs(
                np.mod(sector_angles[None, :] - beta[:, None] + math.pi, 2.0 * math.pi) - math.pi
            )
            primary = (magnitude[:, None] * (diff <= gamma[:, None])).sum(axis=0)
        # Stage 2: hysteresis.
        binary = np.where(
            primary > q.tau_high, True, np.where(primary < q.tau_low, False, self._binary)
        )
        self._binary = binary
        # Stage 3: the turning circles limit the reachable directions.
        v_now = max(self._limiter.last.linear_mps, 0.05)
        r_turn = v_now / self.robot.max_angular_radps
        yaw = pose.yaw_rad
        masked = binary.copy()
        if len(d):
            # Centres of the right and left turning circles, robot frame (x ahead, y left).
            rel = centres
            dr = np.hypot(rel[:, 0], rel[:, 1] + r_turn)
            dl = np.hypot(rel[:, 0], rel[:, 1] - r_turn)
            occupied = magnitude > 0.0
            rel_angle = np.mod(beta - yaw + math.pi, 2.0 * math.pi) - math.pi
            right_block = occupied & (rel_angle < 0.0) & (dr < r_turn + r_rs)
            left_block = occupied & (rel_angle > 0.0) & (dl < r_turn + r_rs)
            phi_r = float(rel_angle[right_block].max()) if np.any(right_block) else -math.pi
            phi_l = float(rel_angle[left_block].min()) if np.any(left_block) else math.pi
            sector_rel = np.mod(sector_angles - yaw + math.pi, 2.0 * math.pi) - math.pi
            masked |= (sector_rel < phi_r) | (sector_rel > phi_l)
        # Stage 4: candidates from the free valleys and the cost function.
        target = math.atan2(gy, gx)
        k_t = round(target / alpha) % n
        k_h = round(yaw / alpha) % n
        k_p = self._previous if self._previous is not None else k_h
        candidates = _candidates(~masked, k_t, q.s_max)
        if not candidates:
            self._previous = None
            error = wrap_angle(target - yaw)
            wanted = VelocityCommand(0.0, q.heading_gain_per_s * error)
            return self.output(wanted, PlanarMode.COLLAPSED, period_s, distance, math.nan)

        def sector_gap(i: int, j: int) -> int:
            gap = abs(i - j) % n
            return min(gap, n - gap)

        best = min(
            candidates,
            key=lambda c: (
                q.mu1 * sector_gap(c, k_t) + q.mu2 * sector_gap(c, k_h) + q.mu3 * sector_gap(c, k_p)
            ),
        )
        self._previous = best
        direction = best * alpha
        speed = self.speed_mps * (1.0 - min(float(primary[best]), q.h_m) / q.h_m)
        return self.steer(pose, direction, speed, q.heading_gain_per_s, period_s, distance)


def _candidates(free: np.ndarray, k_t: int, s_max: int) -> list[int]:
    """Candidate sectors of VFH+ stage 4 from the free sectors of a circular histogram."""
    n = len(free)
    if not np.any(free):
        return []
    if np.all(free):
        return [k_t]
    # Rotate so that index 0 is occupied; valleys are then runs that do not wrap.
    shift = int(np.argmin(free))
    rolled = np.roll(free, -shift)
    out: list[int] = []
    i = 0
    while i < n:
        if not rolled[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and rolled[j + 1]:
            j += 1
        k_r, k_l = i + shift, j + shift  # right (clockwise) and left borders
        width = j - i + 1
        if width > s_max:
            out += [(k_r + s_max // 2) % n, (k_l - s_max // 2) % n]
            offset = (k_t - k_r) % n
            if offset <= width - 1 and s_max // 2 <= offset <= width - 1 - s_max // 2:
                out.append(k_t)
        else:
            out.append(((k_r + k_l) // 2) % n)
        i = j + 1
    return out
