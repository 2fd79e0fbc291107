"""The simulator's imperfections: each model does what it says, and all are off by default."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nfdrive.errors import ConfigError
from nfdrive.interfaces import Goal2D, Pose2D, RangeScan, RobotSpec, VelocityCommand
from nfdrive.runtime.config import load_config
from nfdrive.sim.arena import Arena
from nfdrive.sim.driver import SimConfig, SimPlanarDriver
from nfdrive.sim.lidar import SimLidar
from nfdrive.sim.realism import (
    PROFILES,
    ActuationErrors,
    Actuator,
    Odometry,
    OdometryErrors,
    RealismConfig,
    ScanCorruptor,
    ScanFaults,
    ScanPipeline,
    SectorModel,
    Sectors,
    profile,
)
from nfdrive.sim.sensor import RangeSensor
from nfdrive.sim.world import World

ARENAS = Path(__file__).resolve().parent.parent / "configs" / "arenas"
S_NS = 1_000_000_000
ROBOT = RobotSpec(
    radius_m=0.3,
    max_linear_mps=1.0,
    max_angular_radps=2.0,
    max_linear_accel_mps2=2.0,
    max_angular_accel_radps2=4.0,
)
#: A ring wall of radius 10 around the origin: every beam hits it at 10 m.
_RING = np.c_[
    10.0 * np.cos(np.linspace(0, 2 * math.pi, 720, endpoint=False)),
    10.0 * np.sin(np.linspace(0, 2 * math.pi, 720, endpoint=False)),
]
RING = World(polygons=(_RING,))
#: A wall across the way 5 m ahead of the start, nothing else.
WALL_ARENA = Arena(
    name="wall",
    world=World(segments=np.array([[5.0, -3.0, 5.0, 3.0]])),
    start=Pose2D(0.0, 0.0, 0.0),
    goal=Goal2D(8.0, 0.0, 0.3),
    source=Path("wall.toml"),
)


def _scan(ranges: list[float] | np.ndarray, angles: np.ndarray | None = None) -> RangeScan:
    r = np.asarray(ranges, dtype=np.float64)
    a = np.linspace(-math.pi, math.pi, r.size, endpoint=False) if angles is None else angles
    return RangeScan(stamp_ns=0, angles_rad=a, ranges_m=r, range_max_m=30.0, range_min_m=0.1)


def _driver(realism: RealismConfig, arena: Arena = WALL_ARENA) -> SimPlanarDriver:
    config = SimConfig(arena=ARENAS / "gap.toml", range_max_m=8.0, realism=realism)
    return SimPlanarDriver(config, ROBOT, arena=arena)


# -- defaults ---------------------------------------------------------------------------------
def test_everything_is_off_by_default() -> None:
    scan = _scan([5.0] * 360)
    assert ScanPipeline(RealismConfig(), 0, scan.angles_rad).apply(scan) is scan
    odometry = Odometry(OdometryErrors(), Pose2D(0.0, 0.0, 0.0))
    truth = Pose2D(1.234, -0.5, 0.3)
    assert odometry.update(truth, 0.05) is truth
    actuator = Actuator(ActuationErrors())
    command = VelocityCommand(0.4, 0.1)
    assert actuator.delay(command) is command
    assert list(actuator.segments(0.05, command)) == [(0.05, command)]
    assert SimConfig(arena=Path("a.toml")).realism == RealismConfig()


# -- scan faults ------------------------------------------------------------------------------
def test_dropped_beams_read_nothing_at_their_rate() -> None:
    corruptor = ScanCorruptor(ScanFaults(dropout_prob=0.1), seed=3)
    scan = _scan([5.0] * 1000)
    dropped = [np.count_nonzero(np.isinf(corruptor.apply(scan).ranges_m)) for _ in range(20)]
    # 20 000 beams at p = 0.1: the standard error of the rate is 0.002; 0.01 is 5 of them.
    assert sum(dropped) / 20_000 == pytest.approx(0.1, abs=0.01)
    assert len(set(dropped)) > 1  # a fresh draw each scan


def test_spurious_returns_are_short_of_the_truth_and_within_their_reach() -> None:
    faults = ScanFaults(spurious_prob=0.2, spurious_max_m=1.0)
    corruptor = ScanCorruptor(faults, seed=1)
    true = np.where(np.arange(1000) % 2 == 0, 5.0, 0.6)  # far walls and near ones
    out = corruptor.apply(_scan(true)).ranges_m
    changed = out != true
    assert np.count_nonzero(changed) / 1000 == pytest.approx(0.2, abs=0.05)
    assert np.all(out[changed] < true[changed])
    assert np.all(out[changed] >= 0.1)  # not below the sensor's minimum
    assert np.all(out[changed] <= np.minimum(true[changed], 1.0))


def test_faults_have_their_own_stream_and_repeat_for_a_seed() -> None:
    faults = RealismConfig(scan=ScanFaults(dropout_prob=0.05, spurious_prob=0.01))

    def scans(seed: int, realism: RealismConfig) -> list[np.ndarray]:
        sensor = RangeSensor(
            beams=360, fov_rad=2 * math.pi, range_max_m=30.0, noise_std_m=0.03, seed=seed
        )
        pipeline = ScanPipeline(realism, seed, sensor.angles_rad)
        pose = Pose2D(0.0, 0.0, 0.0)
        return [pipeline.apply(sensor.scan(RING, pose, 0)).ranges_m for _ in range(3)]

    a, b, c = scans(7, faults), scans(7, faults), scans(8, faults)
    clean = scans(7, RealismConfig())
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    # The noise of the beams the faults left alone is the noise without faults.
    for faulty, plain in zip(a, clean, strict=True):
        assert np.count_nonzero(faulty == plain) > 300  # of 360, 6 % of them faulty


# -- sectors ----------------------------------------------------------------------------------
def test_each_sector_is_the_minimum_over_its_arc() -> None:
    rng = np.random.default_rng(0)
    # Beams a quarter of their spacing off the sector edges, so that no beam lies on an edge.
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False) + math.radians(0.125)
    ranges = rng.uniform(0.5, 10.0, 720)
    ranges[rng.random(720) < 0.1] = math.inf
    model = SectorModel(Sectors(count=72, width_deg=5.0), angles)
    out = model.apply(_scan(ranges, angles))
    assert out.angles_rad.size == 72
    assert out.widths_rad is not None
    assert np.allclose(out.widths_rad, math.radians(5.0))
    for centre, value in zip(out.angles_rad, out.ranges_m, strict=True):
        offset = np.mod(angles - centre + math.pi, 2 * math.pi) - math.pi
        arc = (offset >= -math.radians(2.5)) & (offset < math.radians(2.5))
        assert np.count_nonzero(arc) == 10  # 720 beams over 72 sectors, none counted twice
        assert value == np.min(ranges[arc])


def test_a_thin_post_between_sector_centres_is_reported_by_its_sector() -> None:
    # One beam at 4 degrees sees a post at 2 m; the nearest sector centre to it is 2.5 degrees,
    # and the sector's range is the post's: the arc, not the ray through its centre.
    angles = np.radians(np.arange(-180.0, 180.0, 1.0))
    ranges = np.full(angles.size, math.inf)
    ranges[np.argmin(np.abs(angles - math.radians(4.0)))] = 2.0
    out = SectorModel(Sectors(count=72, width_deg=5.0), angles).apply(_scan(ranges, angles))
    hit = np.isfinite(out.ranges_m)
    assert np.count_nonzero(hit) == 1
    assert math.degrees(out.angles_rad[hit][0]) == pytest.approx(2.5)
    assert out.ranges_m[hit][0] == 2.0


def test_sectors_outside_the_field_of_view_are_left_out_and_ranges_floored() -> None:
    sensor = RangeSensor(beams=720, fov_rad=math.radians(270.0), range_max_m=30.0)
    model = SectorModel(Sectors(count=72, width_deg=5.0, resolution_m=0.01), sensor.angles_rad)
    out = model.apply(sensor.scan(RING, Pose2D(0.3333, 0.0, 0.0), 0))
    # 270 degrees cover 54 sectors fully, from the edge at -135 degrees (arcs are half-open);
    # the last beam, at +135 degrees, opens one more.
    assert out.angles_rad.size == 55
    assert np.max(np.abs(out.angles_rad)) < math.radians(140.0)
    assert np.allclose(out.ranges_m * 100.0, np.round(out.ranges_m * 100.0))


def test_overlapping_sectors_are_refused() -> None:
    with pytest.raises(ValueError, match=r"^count: expected at most 72 sectors"):
        Sectors(count=73, width_deg=5.0)


# -- field of view and range ------------------------------------------------------------------
def test_the_field_of_view_hides_what_is_behind_and_the_range_what_is_far() -> None:
    behind = World(circles=np.array([[-3.0, 0.0, 0.5]]))
    far = World(circles=np.array([[12.0, 0.0, 0.5]]))
    pose = Pose2D(0.0, 0.0, 0.0)
    narrow = RangeSensor(beams=720, fov_rad=math.radians(270.0), range_max_m=10.0)
    full = RangeSensor(beams=720, fov_rad=2 * math.pi, range_max_m=10.0)
    assert np.all(np.isinf(narrow.scan(behind, pose, 0).ranges_m))
    assert np.nanmin(full.scan(behind, pose, 0).ranges_m) == pytest.approx(2.5)
    assert np.all(np.isinf(full.scan(far, pose, 0).ranges_m))
    turned = Pose2D(0.0, 0.0, math.pi)  # facing it, it is seen (no beam exactly at 0)
    assert np.nanmin(narrow.scan(behind, turned, 0).ranges_m) == pytest.approx(2.5, abs=1e-3)


# -- odometry ---------------------------------------------------------------------------------
def _drive_straight(errors: OdometryErrors, distance_m: float, step_m: float = 0.05) -> Pose2D:
    odometry = Odometry(errors, Pose2D(0.0, 0.0, 0.0))
    estimate = Pose2D(0.0, 0.0, 0.0)
    for k in range(1, round(distance_m / step_m) + 1):
        estimate = odometry.update(Pose2D(k * step_m, 0.0, 0.0), 0.1)
    return estimate


def test_scale_error_stretches_the_distance() -> None:
    estimate = _drive_straight(OdometryErrors(scale_error=0.02), 10.0)
    assert estimate.x_m == pytest.approx(10.2)
    assert estimate.y_m == pytest.approx(0.0)


def test_yaw_drift_grows_with_the_distance_travelled() -> None:
    errors = OdometryErrors(yaw_drift_rad_per_m=0.01)
    short, long = _drive_straight(errors, 2.0), _drive_straight(errors, 4.0)
    assert short.yaw_rad == pytest.approx(0.02)
    assert long.yaw_rad == pytest.approx(0.04)
    # The position error grows faster: the heading error integrates into a sideways one.
    assert long.y_m > 3.5 * short.y_m > 0.0


def test_gyro_bias_turns_the_estimate_of_a_robot_standing_still() -> None:
    odometry = Odometry(OdometryErrors(yaw_bias_radps=0.002), Pose2D(1.0, 2.0, 0.5))
    estimate = Pose2D(1.0, 2.0, 0.5)
    for _ in range(100):
        estimate = odometry.update(Pose2D(1.0, 2.0, 0.5), 0.1)
    assert (estimate.x_m, estimate.y_m) == (1.0, 2.0)
    assert estimate.yaw_rad == pytest.approx(0.5 + 0.002 * 10.0)


def test_the_controller_sees_the_estimate_and_contact_is_judged_on_the_truth() -> None:
    realism = RealismConfig(odometry=OdometryErrors(scale_error=-0.1))
    with _driver(realism) as driver:
        driver.configure()
        driver.activate()
        driver.read(0)
        driver.write(VelocityCommand(1.0, 0.0))
        obs = driver.read(2 * S_NS)
        assert driver.pose.x_m == pytest.approx(2.0)
        assert obs.pose.x_m == pytest.approx(1.8)  # what odometry believes
        ahead = int(np.argmin(np.abs(obs.scan.angles_rad)))
        assert obs.scan.ranges_m[ahead] == pytest.approx(3.0)  # the lidar sees from the truth
        obs = driver.read(10 * S_NS)
        assert obs.collided is True
        assert driver.pose.x_m == pytest.approx(5.0 - ROBOT.radius_m, abs=1e-5)
        assert obs.pose.x_m == pytest.approx(0.9 * (5.0 - ROBOT.radius_m), abs=1e-5)


# -- actuation --------------------------------------------------------------------------------
def test_lag_reaches_63_percent_after_one_time_constant() -> None:
    tau = 0.2
    actuator = Actuator(ActuationErrors(lag_time_constant_s=tau))
    target = VelocityCommand(1.0, -2.0)
    travelled = sum(dt * v.linear_mps for dt, v in actuator.segments(tau, target))
    assert actuator.velocity.linear_mps == pytest.approx(1.0 - math.exp(-1.0))
    assert actuator.velocity.angular_radps == pytest.approx(-2.0 * (1.0 - math.exp(-1.0)))
    # The distance is the integral of the response, v (t - tau (1 - exp(-t / tau))).
    assert travelled == pytest.approx(tau - tau * (1.0 - math.exp(-1.0)))


def test_a_lagging_base_falls_behind_by_the_time_constant() -> None:
    tau = 0.15
    realism = RealismConfig(actuation=ActuationErrors(lag_time_constant_s=tau))
    with _driver(realism) as driver:
        driver.configure()
        driver.activate()
        driver.read(0)
        driver.write(VelocityCommand(1.0, 0.0))
        for k in range(1, 21):  # 1 s in ticks of 50 ms
            driver.read(k * 50_000_000)
        # Long after the step the base runs at the target, tau seconds behind an ideal one.
        assert driver.pose.x_m == pytest.approx(1.0 - tau * (1.0 - math.exp(-1.0 / tau)))


def test_latency_applies_each_command_ticks_later() -> None:
    actuator = Actuator(ActuationErrors(latency_ticks=2))
    commands = [VelocityCommand(0.1 * k, 0.0) for k in range(1, 6)]
    applied = [actuator.delay(c) for c in commands]
    assert applied == [VelocityCommand.zero(), VelocityCommand.zero(), *commands[:3]]
    actuator.stop()
    assert actuator.delay(commands[0]) == VelocityCommand.zero()


def test_a_delayed_base_starts_moving_a_tick_late() -> None:
    realism = RealismConfig(actuation=ActuationErrors(latency_ticks=1))
    with _driver(realism) as driver:
        driver.configure()
        driver.activate()
        driver.read(0)
        driver.write(VelocityCommand(1.0, 0.0))
        assert driver.read(S_NS // 10).pose.x_m == 0.0
        driver.write(VelocityCommand(1.0, 0.0))
        assert driver.read(2 * S_NS // 10).pose.x_m == pytest.approx(0.1)


# -- configuration and profiles ---------------------------------------------------------------
def _config_with(tmp_path: Path, driver: str, table: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(
        (Path(__file__).resolve().parent.parent / "configs" / "barn_nav.toml")
        .read_text(encoding="utf-8")
        .replace('arena = "arenas/barn_sample.json"', f'arena = "{ARENAS / "gap.toml"}"')
        .replace("arena_index = 0\n", "")
        + table.replace("DRIVER", driver),
        encoding="utf-8",
    )
    return path


def test_realism_is_read_from_the_config(tmp_path: Path) -> None:
    table = "[driver.DRIVER.realism.odometry]\nscale_error = 0.02\n"
    config = load_config(_config_with(tmp_path, "sim", table))
    assert config.driver_options.realism.odometry.scale_error == 0.02
    assert config.driver_options.realism.scan == ScanFaults()


def test_a_bad_realism_value_names_its_key(tmp_path: Path) -> None:
    table = "[driver.DRIVER.realism.scan]\ndropout_prob = 1.5\n"
    with pytest.raises(ConfigError, match=r"driver\.sim\.realism\.scan\.dropout_prob: expected"):
        load_config(_config_with(tmp_path, "sim", table))


def test_a_lidar_refuses_the_base_realism() -> None:
    config = SimConfig(
        arena=ARENAS / "gap.toml", realism=RealismConfig(odometry=OdometryErrors(0.02))
    )
    with pytest.raises(ConfigError, match=r"sim_lidar\.realism\.odometry: a lidar has no"):
        SimLidar(config, ROBOT)


def test_profiles_grow_from_ideal_to_robot() -> None:
    assert profile("ideal").realism == RealismConfig()
    assert profile("ideal").noise_std_m == 0.0
    lidar, robot = profile("lidar"), profile("robot")
    assert lidar.noise_std_m > 0.0
    assert lidar.realism.scan.active
    assert lidar.realism.odometry == OdometryErrors()
    assert robot.realism.scan == lidar.realism.scan
    assert robot.realism.odometry.active
    assert robot.realism.actuation.lag_time_constant_s > 0.0
    assert robot.realism.actuation.latency_ticks >= 1
    assert PROFILES["sectors"].realism.sectors.count == 72
    with pytest.raises(ValueError, match="expected one of ideal, lidar, robot"):
        profile("perfect")


def test_a_companion_lidar_reports_sectors_too() -> None:
    config = SimConfig(
        arena=ARENAS / "gap.toml", realism=RealismConfig(sectors=Sectors(count=72, width_deg=5.0))
    )
    lidar = SimLidar(config, ROBOT)
    lidar.open()
    scan = lidar.read(0, Pose2D(0.0, 0.0, 0.0))
    assert scan.angles_rad.size == 72  # a 360-degree sensor fills every sector
    assert scan.widths_rad is not None
    assert np.allclose(scan.widths_rad, math.radians(5.0))
