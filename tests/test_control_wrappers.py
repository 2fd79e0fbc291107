"""Wrappers around a planar controller: the scan filter and the recovery manoeuvres."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfdrive.control.planar import PlanarMode, PlanarOutput
from nfdrive.control.recovery import Manoeuvre, RecoveringController, RecoveryParams
from nfdrive.control.scan_filter import ScanFilterParams, filter_scan
from nfdrive.interfaces import Goal2D, PlanarObservation, Pose2D, RangeScan, VelocityCommand

RADIUS_M = 0.25
GOAL = Goal2D(10.0, 0.0, 0.5)
TICK_NS = 50_000_000
ANGLES = np.linspace(-math.radians(135.0), math.radians(135.0), 720)


def _scan(ranges: np.ndarray, widths: np.ndarray | None = None) -> RangeScan:
    angles = ANGLES if ranges.size == ANGLES.size else np.linspace(-1.0, 1.0, ranges.size)
    return RangeScan(0, angles, ranges, range_max_m=30.0, range_min_m=0.1, widths_rad=widths)


# -- scan filter ------------------------------------------------------------------------------
def test_a_clean_scan_passes_unchanged() -> None:
    ranges = np.full(720, 3.0) + 0.01 * np.sin(np.arange(720))
    scan = _scan(ranges)
    assert filter_scan(scan, RADIUS_M, ScanFilterParams()) is scan


def test_returns_inside_the_body_and_isolated_echoes_are_dropped_a_post_is_kept() -> None:
    ranges = np.full(720, math.inf)
    ranges[100] = 0.15  # inside the 0.25 m disk
    ranges[300] = 0.6  # a lone echo in free space
    ranges[500:511] = 2.0 + 0.02 * np.arange(11)  # a post at 2 m, 11 beams wide
    out = filter_scan(_scan(ranges), RADIUS_M, ScanFilterParams()).ranges_m
    assert math.isinf(out[100])
    assert math.isinf(out[300])
    assert np.array_equal(out[500:511], ranges[500:511])
    assert np.count_nonzero(np.isfinite(out)) == 11


def test_sectors_keep_their_neighbours_and_lose_only_the_body() -> None:
    ranges = np.array([5.0, 0.2, 1.0, 5.0, 9.0])
    widths = np.full(5, math.radians(5.0))
    out = filter_scan(_scan(ranges, widths), RADIUS_M, ScanFilterParams()).ranges_m
    assert math.isnan(out[1])  # unknown: not "nothing in this sector" (inf)
    assert list(out[[0, 2, 3, 4]]) == [5.0, 1.0, 5.0, 9.0]


def test_a_sector_return_the_filter_drops_does_not_clear_the_obstacle_it_stood_for() -> None:
    # A post 0.45 m ahead in the middle one of three 5-degree sectors, in the memory of plus.
    # Closer, the nearest of the sector's noisy beams falls inside the 0.25 m body and the
    # filter drops it, scan after scan: the post must stay in the memory (as "nothing there"
    # two such scans would clear it, and the robot drive into it).
    from nfdrive.control.planar import PlanarParams
    from nfdrive.control.planar_plus import PlanarPlusController
    from nfdrive.control.scan_filter import ScanFilteringController
    from nfdrive.interfaces import RobotSpec

    inner = PlanarPlusController(PlanarParams(), RobotSpec(RADIUS_M, 1.0, 3.0, 2.0, 8.0))
    wrapper = ScanFilteringController(inner, RADIUS_M)
    widths = np.full(3, math.radians(5.0))
    angles = np.radians([-5.0, 0.0, 5.0])
    pose = Pose2D(0.0, 0.0, 0.0)
    for k, middle in enumerate([0.45, 0.22, 0.23, 0.21, 0.22]):
        scan = RangeScan(
            k * TICK_NS,
            angles,
            np.array([math.inf, middle, math.inf]),
            30.0,
            range_min_m=0.1,
            widths_rad=widths,
        )
        wrapper.update(
            PlanarObservation(k * TICK_NS, pose, k * TICK_NS, scan), GOAL, k * TICK_NS, 0.05
        )
    post = np.hypot(inner._points[:, 0] - 0.45, inner._points[:, 1]) < 0.05
    assert np.count_nonzero(post) > 0
    ahead = int(np.argmin(np.abs(inner.directions_rad)))
    # Straight ahead still ends at the post (0.45 m less the radius; 2 m of horizon without it).
    assert inner.free_m[ahead] == pytest.approx(0.45 - RADIUS_M, abs=0.01)


def test_the_median_shrinks_range_noise_keeps_an_edge_and_fills_a_dropped_beam() -> None:
    rng = np.random.default_rng(3)
    true = np.where(np.arange(720) < 360, 1.0, 2.0)  # a step from 1 m to 2 m
    noisy = true + rng.normal(0.0, 0.03, 720)
    noisy[100] = math.inf  # a dropped beam on the near surface
    params = ScanFilterParams(speckle_tolerance_m=0.0, median_beams=2)
    out = filter_scan(_scan(noisy), RADIUS_M, params).ranges_m
    interior = np.r_[5:355, 365:715]
    raw_error = np.std((noisy - true)[interior][np.isfinite(noisy[interior])])
    assert np.std((out - true)[interior]) < 0.65 * raw_error  # median of 5: about 0.54
    assert out[100] == pytest.approx(1.0, abs=0.1)
    # The edge stays between the same two beams.
    assert np.all(out[350:358] < 1.5)
    assert np.all(out[362:370] > 1.5)
    # Off by default: the scan passes unchanged.
    clean = _scan(true)
    assert filter_scan(clean, RADIUS_M, ScanFilterParams()) is clean


class _Seen:
    """An inner controller that keeps the scans it was given."""

    params = None
    directions_rad = np.zeros(1)

    def __init__(self) -> None:
        self.scans: list[RangeScan] = []

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> None:
        self.scans.append(observation.scan)

    def reset(self) -> None:
        self.scans.clear()


def test_persistence_drops_a_one_scan_echo_in_a_sector_and_keeps_an_obstacle() -> None:
    from nfdrive.control.scan_filter import ScanFilteringController

    widths = np.full(5, math.radians(5.0))
    inner = _Seen()
    wrapper = ScanFilteringController(inner, RADIUS_M, ScanFilterParams(persist_tolerance_m=0.1))
    scans = [
        [math.inf, 2.0, math.inf, math.inf, 9.0],
        [math.inf, 2.02, 0.6, math.inf, 9.0],  # a false echo at 0.6 m in sector 2
        [math.inf, 2.04, math.inf, 8.95, math.inf],  # the far return moved by one sector
    ]
    for k, ranges in enumerate(scans):
        observation = PlanarObservation(
            k, Pose2D(0.0, 0.0, 0.0), k, _scan(np.array(ranges), widths)
        )
        wrapper.update(observation, GOAL, k, 0.05)
    first, second, third = (s.ranges_m for s in inner.scans)
    assert list(first) == scans[0]  # nothing to compare with yet
    assert math.isnan(second[2])  # the one-scan echo is gone (unknown, not "nothing there")
    assert second[1] == 2.02  # the obstacle seen twice stays
    assert third[3] == 8.95  # confirmed by the neighbouring sector of the scan before


# -- recovery ---------------------------------------------------------------------------------
class _Stuck:
    """An inner controller whose peak collapses while ``collapsed`` says so (else it drives
    straight ahead at 1 m/s)."""

    params = None
    directions_rad = np.zeros(1)

    def __init__(self) -> None:
        self.collapsed = True
        self.updates = 0

    def reset(self) -> None:
        self.updates = 0

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> PlanarOutput:
        self.updates += 1
        mode = PlanarMode.COLLAPSED if self.collapsed else PlanarMode.MOVING
        command = VelocityCommand.zero() if self.collapsed else VelocityCommand(1.0, 0.0)
        zeros = np.zeros(4)
        return PlanarOutput(command, mode, zeros, zeros, -1, math.nan, 0.0, 0.0, 10.0)


class _World:
    """Integrates the wrapper's commands on a point robot, tick by tick."""

    def __init__(self, controller: RecoveringController) -> None:
        self.controller = controller
        self.pose = Pose2D(0.0, 0.0, 0.0)
        self.now_ns = 0

    def tick(self) -> PlanarOutput:
        scan = _scan(np.full(720, math.inf))
        obs = PlanarObservation(self.now_ns, self.pose, self.now_ns, scan)
        out = self.controller.update(obs, GOAL, self.now_ns, TICK_NS * 1e-9)
        dt = TICK_NS * 1e-9
        v, w = out.command.linear_mps, out.command.angular_radps
        p = self.pose
        self.pose = Pose2D(
            p.x_m + v * dt * math.cos(p.yaw_rad),
            p.y_m + v * dt * math.sin(p.yaw_rad),
            p.yaw_rad + w * dt,
        )
        self.now_ns += TICK_NS
        return out

    def drive(self, ticks: int) -> None:
        """Let the inner controller drive (it lays the wrapper's crumbs)."""
        for _ in range(ticks):
            self.tick()


def test_a_lasting_collapse_rotates_then_backs_out_along_the_path_then_gives_up() -> None:
    inner = _Stuck()
    params = RecoveryParams(collapse_s=1.0, max_attempts=2, backout_m=1.0)
    controller = RecoveringController(inner, params)
    world = _World(controller)
    inner.collapsed = False
    world.drive(40)  # 2 m straight along +x: crumbs every 0.1 m
    inner.collapsed = True
    # A collapse shorter than collapse_s is passed through.
    for _ in range(19):
        assert world.tick().command == VelocityCommand.zero()
    # Then a re-scan: a full turn on the spot.
    turn = [world.tick() for _ in range(140)]
    assert controller.log[0][1] is Manoeuvre.ROTATE
    spinning = [o for o in turn if o.command.angular_radps > 0.0]
    assert all(o.command.linear_mps == 0.0 for o in spinning)
    assert all(o.mode is PlanarMode.MOVING for o in spinning)
    assert sum(o.command.angular_radps for o in spinning) * TICK_NS * 1e-9 == pytest.approx(
        2.0 * math.pi, abs=0.06
    )
    assert world.pose.x_m == pytest.approx(2.0)
    # After the turn and another collapse_s: back out, reversing along the way it came.
    for _ in range(400):
        world.tick()
    assert [m for _, m in controller.log] == [Manoeuvre.ROTATE, Manoeuvre.BACK_OUT]
    assert world.pose.x_m == pytest.approx(1.0, abs=0.1)
    assert world.pose.y_m == pytest.approx(0.0, abs=0.02)
    # Out of attempts: the collapse passes through, and the wrapper says why.
    assert controller.attempts == 2
    assert world.tick().command == VelocityCommand.zero()
    assert controller.gave_up is not None
    assert "2 recovery attempts (rotate, back_out)" in controller.gave_up
    assert inner.updates == 40 + 19 + 140 + 400 + 1  # the inner controller ran every tick


def test_the_inner_controller_takes_over_as_soon_as_its_peak_returns() -> None:
    inner = _Stuck()
    controller = RecoveringController(inner, RecoveryParams(collapse_s=0.5))
    world = _World(controller)
    for _ in range(12):
        world.tick()
    assert controller.attempts == 1
    inner.collapsed = False
    out = world.tick()
    assert out.command == VelocityCommand(1.0, 0.0)  # the inner controller's own command
    assert controller.gave_up is None


def test_no_attempts_allowed_means_the_old_stop() -> None:
    inner = _Stuck()
    controller = RecoveringController(inner, RecoveryParams(max_attempts=0))
    world = _World(controller)
    assert all(world.tick().command == VelocityCommand.zero() for _ in range(100))
    assert controller.gave_up == "peak collapsed after 0 recovery attempts (none allowed)"
