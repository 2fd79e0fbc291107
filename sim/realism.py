"""How the simulated base lies like real hardware: scan faults, coarse sectors, odometry drift,
actuation lag and command latency.

Every part is a key of ``[driver.sim.realism]`` (or ``[driver.sim_lidar.realism]`` for the scan
parts) and every part is off by default, so a config without the table runs exactly as before,
bit for bit. Range noise itself stays where it always was (``noise_std_m`` of the sensor).
:data:`PROFILES` names the levels ``nfdrive bench nav --realism`` uses; the README and
:data:`PROFILE_SOURCES` say where each level comes from.

The models are deterministic for a seed: each draws from its own stream derived from the
sensor's seed, so switching one on changes neither the range noise nor another model's draws.
Collisions stay judged on the true pose: the driver moves the true pose and hands the
controller the odometry estimate.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from nfdrive.geometry import wrap_angle
from nfdrive.interfaces import FloatArray, Pose2D, RangeScan, VelocityCommand, require

#: Sub-streams of the seed (``numpy`` seed sequences ``[seed, stream]``), one per model.
_SCAN_FAULT_STREAM = 18_001
#: Longest step of the lag's piecewise-constant velocity, as a fraction of its time constant
#: (the average velocity over each step is exact; the step bounds the shape error of the path).
_LAG_STEP_FRACTION = 0.1


# -- configuration ----------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ScanFaults:
    """Beams that return nothing and beams that return a false short echo."""

    #: Probability that a beam returns nothing (reads ``inf``): dark or glancing surfaces, glass.
    #: Realistic: 0.01.
    dropout_prob: float = 0.0
    #: Probability that a beam returns a spurious echo short of the true range: dust, rain,
    #: mixed pixels at edges. The false range is uniform in ``[range_min, min(true, max)]``.
    #: Realistic: 0.002.
    spurious_prob: float = 0.0
    #: Farthest spurious echo (m). Realistic: 1.
    spurious_max_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("dropout_prob", "spurious_prob"):
            value = getattr(self, name)
            require(0.0 <= value <= 1.0, name, "a probability in [0, 1]", value)
        require(
            0.0 < self.spurious_max_m < math.inf,
            "spurious_max_m",
            "a positive finite number",
            self.spurious_max_m,
        )

    @property
    def active(self) -> bool:
        """Whether any fault is switched on."""
        return self.dropout_prob > 0.0 or self.spurious_prob > 0.0


@dataclass(frozen=True, slots=True)
class Sectors:
    """The scan reduced to coarse sectors, each the nearest return over its arc (as an
    autopilot's OBSTACLE_DISTANCE or a sonar ring reports), centred on the heading."""

    #: Number of sectors; 0 keeps the rays as cast. OBSTACLE_DISTANCE: 72.
    count: int = 0
    #: Full angular width of each sector (degrees); ``count * width_deg <= 360``.
    #: OBSTACLE_DISTANCE: 5.
    width_deg: float = 5.0
    #: Ranges are floored to this step (m), e.g. 0.01 for OBSTACLE_DISTANCE's centimetres;
    #: 0 keeps them as measured.
    resolution_m: float = 0.0

    def __post_init__(self) -> None:
        require(self.count >= 0, "count", "an integer >= 0", self.count)
        require(0.0 < self.width_deg <= 360.0, "width_deg", "degrees in (0, 360]", self.width_deg)
        require(
            self.count * self.width_deg <= 360.0 + 1e-9,
            "count",
            f"at most {int(360.0 // self.width_deg)} sectors of {self.width_deg:g} degrees "
            "(they must not overlap)",
            self.count,
        )
        require(
            0.0 <= self.resolution_m < math.inf,
            "resolution_m",
            "a finite number >= 0",
            self.resolution_m,
        )


@dataclass(frozen=True, slots=True)
class OdometryErrors:
    """Pose from wheel odometry (and a gyro), drifting away from the truth."""

    #: Relative error of the distance travelled: the estimate moves ``(1 + e)`` times as far
    #: (wheel radius off, tyre wear, slip). Realistic: 0.02.
    scale_error: float = 0.0
    #: Heading error gained per metre travelled (rad/m): unequal wheels on a differential drive
    #: whose heading comes from the wheels alone. 0.005 for an uncalibrated base without a
    #: gyro; 0 in the ``robot`` profile, whose heading comes from the IMU (as a Jackal's does).
    yaw_drift_rad_per_m: float = 0.0
    #: Heading error gained per second, moving or not (rad/s): a gyro's residual bias after the
    #: standstill calibration at start-up. Realistic: 0.0007 (0.04 deg/s).
    yaw_bias_radps: float = 0.0

    def __post_init__(self) -> None:
        require(
            -0.5 <= self.scale_error <= 0.5,
            "scale_error",
            "a number in [-0.5, 0.5]",
            self.scale_error,
        )
        for name in ("yaw_drift_rad_per_m", "yaw_bias_radps"):
            value = getattr(self, name)
            require(abs(value) <= 1.0, name, "a number in [-1, 1]", value)

    @property
    def active(self) -> bool:
        """Whether the estimate differs from the truth at all."""
        return (
            self.scale_error != 0.0 or self.yaw_drift_rad_per_m != 0.0 or self.yaw_bias_radps != 0.0
        )


@dataclass(frozen=True, slots=True)
class ActuationErrors:
    """A base that answers late and slowly."""

    #: Time constant of the base's first-order velocity response (s); 0: it follows at once.
    #: Realistic: 0.15.
    lag_time_constant_s: float = 0.0
    #: Commands take effect this many writes (control ticks) after they were written.
    #: Realistic: 1.
    latency_ticks: int = 0

    def __post_init__(self) -> None:
        require(
            0.0 <= self.lag_time_constant_s <= 10.0,
            "lag_time_constant_s",
            "a number of seconds in [0, 10]",
            self.lag_time_constant_s,
        )
        require(
            0 <= self.latency_ticks <= 100,
            "latency_ticks",
            "an integer in [0, 100]",
            self.latency_ticks,
        )


@dataclass(frozen=True, slots=True)
class RealismConfig:
    """Every imperfection of the simulated base (``[driver.sim.realism]``); all off by default.
    The realistic levels in the fields' comments are the ``robot`` profile's; where each comes
    from is in :data:`PROFILE_SOURCES`."""

    scan: ScanFaults = field(default_factory=ScanFaults)
    sectors: Sectors = field(default_factory=Sectors)
    odometry: OdometryErrors = field(default_factory=OdometryErrors)
    actuation: ActuationErrors = field(default_factory=ActuationErrors)


# -- profiles ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RealismProfile:
    """A named level of realism: the sensor's range noise and everything else."""

    noise_std_m: float
    realism: RealismConfig


_LIDAR_SCAN = ScanFaults(dropout_prob=0.01, spurious_prob=0.002, spurious_max_m=1.0)
_ROBOT = RealismConfig(
    scan=_LIDAR_SCAN,
    # Distance from the wheels, heading from the IMU's gyro (PROFILE_SOURCES).
    odometry=OdometryErrors(scale_error=0.02, yaw_drift_rad_per_m=0.0, yaw_bias_radps=0.0007),
    actuation=ActuationErrors(lag_time_constant_s=0.15, latency_ticks=1),
)

#: The levels of ``nfdrive bench nav --realism``.
PROFILES: dict[str, RealismProfile] = {
    # Perfect sensing and pose: today's benchmark.
    "ideal": RealismProfile(0.0, RealismConfig()),
    # A typical 2-D lidar: noise, dropped beams, spurious short echoes; pose still perfect.
    "lidar": RealismProfile(0.03, RealismConfig(scan=_LIDAR_SCAN)),
    # The lidar on a real base: odometry drift, a slow base, a tick of latency.
    "robot": RealismProfile(0.03, _ROBOT),
    # The robot, its lidar reduced to 72 sectors of 5 degrees in centimetres (OBSTACLE_DISTANCE).
    "sectors": RealismProfile(
        0.03,
        RealismConfig(
            scan=_LIDAR_SCAN,
            sectors=Sectors(count=72, width_deg=5.0, resolution_m=0.01),
            odometry=_ROBOT.odometry,
            actuation=_ROBOT.actuation,
        ),
    ),
}

#: Where the levels come from (also in the README).
PROFILE_SOURCES = {
    "noise_std_m": "2-D lidar datasheets: SICK LMS111 (the BARN Jackal's) statistical error "
    "12 mm, systematic 30 mm; Hokuyo UTM-30LX accuracy 30 mm (0.1-10 m); taken as 3 cm",
    "dropout_prob": "no datasheet figure; a few beams per scan lost on dark, glossy or glancing "
    "surfaces: 1 %",
    "spurious_prob": "no datasheet figure; mixed pixels and dust: 0.2 % of beams, within 1 m",
    "scale_error": "uncalibrated wheel odometry, Borenstein & Feng (UMBmark, 1996): a few "
    "percent of distance (wheel radius, tyre wear, slip); taken as 2 %",
    "yaw_drift_rad_per_m": "0 in the robot profile: a Jackal's heading comes from its IMU "
    "(jackal/jackal, jackal_control/config/robot_localization.yaml: the EKF fuses the IMU's "
    "yaw and yaw rate, the wheels only their velocities); for a base without a gyro, a 0.2 % "
    "wheel-diameter mismatch on a 0.37 m track gives 0.005 rad/m",
    "yaw_bias_radps": "the gyro's bias left after the standstill calibration at start-up: "
    "ArduPilot's AP_InertialSensor::_init_gyro accepts the offset once successive averages "
    "agree within GYRO_INIT_MAX_DIFF_DPS = 0.1 deg/s and aims at 0.04 deg/s; taken as "
    "0.04 deg/s = 0.0007 rad/s",
    "lag_time_constant_s": "first-order velocity response of a small skid-steer base: 0.15 s",
    "latency_ticks": "one control period between the command and the wheels (50 ms at 20 Hz)",
}


def profile(name: str) -> RealismProfile:
    """The profile called ``name``; ValueError naming the choices otherwise."""
    if name not in PROFILES:
        raise ValueError(f"realism profile {name!r}: expected one of {', '.join(PROFILES)}")
    return PROFILES[name]


# -- scan models ------------------------------------------------------------------------------
class ScanCorruptor:
    """Drops beams and injects spurious short echoes, from its own random stream.

    Three numbers are drawn per beam per scan whatever the outcome, so the stream (and every
    later scan) does not depend on what was hit.
    """

    def __init__(self, faults: ScanFaults, seed: int) -> None:
        self.faults = faults
        self._rng = np.random.default_rng([seed, _SCAN_FAULT_STREAM])

    def apply(self, scan: RangeScan) -> RangeScan:
        """``scan`` with its faults."""
        f = self.faults
        if not f.active:
            return scan
        ranges = np.array(scan.ranges_m, dtype=np.float64)
        draws = self._rng.random((3, ranges.size))
        ranges[draws[0] < f.dropout_prob] = math.inf
        spurious = draws[1] < f.spurious_prob
        top = np.minimum(np.minimum(scan.ranges_m, f.spurious_max_m), scan.range_max_m)
        low = scan.range_min_m
        false_m = low + draws[2] * np.maximum(top - low, 0.0)
        ranges[spurious] = false_m[spurious]
        ranges.setflags(write=False)
        return RangeScan(
            stamp_ns=scan.stamp_ns,
            angles_rad=scan.angles_rad,
            ranges_m=ranges,
            range_max_m=scan.range_max_m,
            range_min_m=scan.range_min_m,
            widths_rad=scan.widths_rad,
        )


def sector_centres(sectors: Sectors) -> FloatArray:
    """Sector centres relative to the heading, symmetric about it, in increasing order."""
    width = math.radians(sectors.width_deg)
    return (np.arange(sectors.count, dtype=np.float64) - 0.5 * (sectors.count - 1)) * width


class SectorModel:
    """A scan of fixed beam angles reduced to sectors: each the minimum over the beams within
    its arc (edges half-open), ``inf`` when none of them hit. Sectors that hold no beam at all
    (outside the field of view) are left out, as a driver leaves out "unknown" sectors."""

    def __init__(self, sectors: Sectors, beam_angles_rad: FloatArray) -> None:
        self.sectors = sectors
        width = math.radians(sectors.width_deg)
        centres = sector_centres(sectors)
        # Each beam in exactly one sector: the arcs are [edge + k w, edge + (k + 1) w).
        first_edge = centres[0] - 0.5 * width
        k = np.floor(np.mod(beam_angles_rad - first_edge, 2.0 * math.pi) / width).astype(np.intp)
        if sectors.count * width >= 2.0 * math.pi - 1e-9:
            k %= sectors.count  # a full ring: the last edge is the first one
        self._beams = np.nonzero(k < sectors.count)[0]
        self._sector_of_beam = k[self._beams]
        seen = np.unique(self._sector_of_beam)
        self._seen = seen
        self.angles_rad = centres[seen]
        self.angles_rad.setflags(write=False)
        self.widths_rad = np.full(seen.size, width)
        self.widths_rad.setflags(write=False)

    def apply(self, scan: RangeScan) -> RangeScan:
        """The sectors of ``scan`` (whose beams must be the ones this model was built for)."""
        nearest = np.full(self.sectors.count, math.inf)
        np.minimum.at(nearest, self._sector_of_beam, scan.ranges_m[self._beams])
        ranges = nearest[self._seen]
        step = self.sectors.resolution_m
        if step > 0.0:
            hit = np.isfinite(ranges)
            ranges[hit] = np.floor(ranges[hit] / step) * step
        ranges.setflags(write=False)
        return RangeScan(
            stamp_ns=scan.stamp_ns,
            angles_rad=self.angles_rad,
            ranges_m=ranges,
            range_max_m=scan.range_max_m,
            range_min_m=scan.range_min_m,
            widths_rad=self.widths_rad,
        )


class ScanPipeline:
    """What the simulated sensor reports: the cast scan, with faults, then reduced to sectors."""

    def __init__(self, config: RealismConfig, seed: int, beam_angles_rad: FloatArray) -> None:
        self._faults = ScanCorruptor(config.scan, seed) if config.scan.active else None
        self._sectors = (
            SectorModel(config.sectors, beam_angles_rad) if config.sectors.count > 0 else None
        )

    def apply(self, scan: RangeScan) -> RangeScan:
        """``scan`` as the imperfect sensor reports it (unchanged with everything off)."""
        if self._faults is not None:
            scan = self._faults.apply(scan)
        if self._sectors is not None:
            scan = self._sectors.apply(scan)
        return scan


# -- pose -------------------------------------------------------------------------------------
class Odometry:
    """A dead-reckoned pose: the true motion between reads, with scale and heading errors.

    Each increment is the chord between two true poses (signed by the direction of travel)
    and the change of heading; the estimate moves ``(1 + scale_error)`` times the chord and
    turns by the true turn plus ``yaw_drift_rad_per_m`` per metre and ``yaw_bias_radps`` per
    second. With every error 0 the estimate is the truth itself.
    """

    def __init__(self, errors: OdometryErrors, start: Pose2D) -> None:
        self.errors = errors
        self._truth = start
        self._estimate = start

    def update(self, truth: Pose2D, dt_s: float) -> Pose2D:
        """The estimate after the base moved to ``truth`` over ``dt_s``."""
        e = self.errors
        if not e.active:
            self._truth = self._estimate = truth
            return truth
        prev = self._truth
        dx, dy = truth.x_m - prev.x_m, truth.y_m - prev.y_m
        forward = dx * math.cos(prev.yaw_rad) + dy * math.sin(prev.yaw_rad)
        chord_m = math.copysign(math.hypot(dx, dy), forward)
        dyaw = wrap_angle(truth.yaw_rad - prev.yaw_rad)
        dyaw_est = dyaw + e.yaw_drift_rad_per_m * abs(chord_m) + e.yaw_bias_radps * dt_s
        est = self._estimate
        heading = est.yaw_rad + 0.5 * dyaw_est
        dist = (1.0 + e.scale_error) * chord_m
        self._estimate = Pose2D(
            est.x_m + dist * math.cos(heading),
            est.y_m + dist * math.sin(heading),
            wrap_angle(est.yaw_rad + dyaw_est),
        )
        self._truth = truth
        return self._estimate


# -- actuation --------------------------------------------------------------------------------
class Actuator:
    """Command latency (a queue of ``latency_ticks`` writes) and a first-order velocity lag."""

    def __init__(self, errors: ActuationErrors) -> None:
        self.errors = errors
        self._queue: collections.deque[VelocityCommand] = collections.deque(
            [VelocityCommand.zero()] * errors.latency_ticks
        )
        #: The base's actual velocity (the lag's state).
        self.velocity = VelocityCommand.zero()

    def delay(self, command: VelocityCommand) -> VelocityCommand:
        """The command that takes effect now that ``command`` was written."""
        if not self._queue:
            return command
        self._queue.append(command)
        return self._queue.popleft()

    def stop(self) -> None:
        """The base stands still (a contact, a deactivation): nothing queued, no motion."""
        self._queue = collections.deque([VelocityCommand.zero()] * self.errors.latency_ticks)
        self.velocity = VelocityCommand.zero()

    def segments(
        self, duration_s: float, target: VelocityCommand
    ) -> Iterator[tuple[float, VelocityCommand]]:
        """Pieces ``(dt_s, velocity)`` of constant velocity that drive ``target`` for
        ``duration_s``: the whole span at the target without lag; with it, short steps each
        at the exact mean of the exponential response over the step."""
        tau = self.errors.lag_time_constant_s
        if tau == 0.0:
            self.velocity = target
            yield duration_s, target
            return
        steps = max(1, math.ceil(duration_s / (_LAG_STEP_FRACTION * tau)))
        h = duration_s / steps
        decay = math.exp(-h / tau)
        mean_gain = tau / h * (1.0 - decay)
        for _ in range(steps):
            v0 = self.velocity
            mean = VelocityCommand(
                target.linear_mps + (v0.linear_mps - target.linear_mps) * mean_gain,
                target.angular_radps + (v0.angular_radps - target.angular_radps) * mean_gain,
            )
            self.velocity = VelocityCommand(
                target.linear_mps + (v0.linear_mps - target.linear_mps) * decay,
                target.angular_radps + (v0.angular_radps - target.angular_radps) * decay,
            )
            yield h, mean
