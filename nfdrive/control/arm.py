"""The arm controller of section IV: joint positions and obstacles in, joint targets out.

Task decomposition as in the paper: the flange position is controlled by a field on the neural
sphere, the arm angle by a field of two neurons, the orientation is held constant. Each tick:

1. eq. 6: the target stimulus from the vector flange -> goal, in the base frame;
2. eq. 12-16: a virtual step of ``virtual_step_m`` along every codebook direction, solved by
   the inverse kinematics at the current arm angle and branch; the time-to-contact of every
   link-obstacle pair and of every joint limit, against the time to the target (eq. 15),
   blocks a direction (``s''``); so does a step with no solution inside the limits;
3. eq. 3: both fields are stepped (sub-stepped so that ``dt/tau <= max_step_ratio``);
4. eq. 9-11: the selected direction and ``v' sigma(u_w)`` give the flange's step, the arm-angle
   field the elbow's; the new pose is solved by the inverse kinematics and the joint targets are
   kept within the velocity and position limits.

Decisions the paper leaves open:

* time-to-contact per link-obstacle pair (the minimum over pairs), not of the single minimum
  distance: a near but fixed link (the base) would otherwise hide an approaching one;
* distances count from ``clearance_m`` around every link, so "contact" keeps that margin;
* the arm angle's target is the side that increases the arm's clearance while an obstacle is
  within ``influence_m``, otherwise the preferred arm angle (the start's); within a dead band
  there is no target and the elbow rests (two neurons cannot express "stay");
* contacts count only within ``contact_horizon_m`` along a direction (never beyond the
  target), as section III limits ``d_thres`` by the sensor range: eq. 13's linear extrapolation
  over the whole way to a far target blocks nearly a hemisphere around any obstacle; joint
  limits count only within ``limit_horizon_rad`` for the same reason;
* obstacles that cannot block any candidate (a link's clearance changes by at most its end
  points' motion) are skipped, exactly, where the paper skips all but the nearest one;
* the readout refines eq. 9 below the codebook's resolution: when the target direction lies in
  the active peak and is free, the flange moves straight at the target (the human reaching the
  paper cites); otherwise along the activation-weighted mean of the top of the peak;
* the step finally sent is bounded once more (clearance minus the links' motion > 0), else the
  arm holds (BLOCKED); the branch (signs of q2, q4, q6) is the start's and never changes.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from nfdrive import compiled
from nfdrive.compiled import Kernels
from nfdrive.field import (
    FieldParams,
    KernelParams,
    NeuralField,
    OutputFunction,
    apply_obstacles,
    codebook_interaction,
    select,
    speed_factor,
    target_stimulus,
)
from nfdrive.field.sphere import SPHERE_AREA, SPHERE_NEURONS, sphere_codebook
from nfdrive.field.ttc import PAIR_SHARE, contact_blocked, pair_codebook, time_to_contact
from nfdrive.interfaces import ArmGoal, ArmObservation, FloatArray, JointCommand, require
from nfdrive.kinematics.arm import (
    ArmModel,
    BoolArray,
    IKSolution,
    IntArray,
    branch_of,
    forward_kinematics,
    inverse_kinematics,
)
from nfdrive.kinematics.geometry import Obstacles, link_clearances, point_clearance

#: The sphere's field: the planar defaults with a stronger excitation, since a peak of the same
#: angular width covers less measure on the sphere (``pi gamma^2`` against ``gamma sqrt(pi)``).
SPHERE_FIELD = FieldParams(
    tau_s=0.05,
    resting_level=0.5,
    kernel=KernelParams(excitation=12.0, width_rad=0.4, global_inhibition=3.0),
    output=OutputFunction.SIGMOID,
    output_beta=4.0,
)

#: The arm angle's two neurons: a little self-excitation (a temporal filter), mutual
#: inhibition so only one side wins, no memory strong enough to resist a change of side.
PAIR_FIELD = FieldParams(
    tau_s=0.05,
    resting_level=0.5,
    kernel=KernelParams(excitation=1.5, width_rad=0.4, global_inhibition=1.0),
    output=OutputFunction.SIGMOID,
    output_beta=4.0,
)

#: Shrinks of a step by its joint-velocity ratio squared, after three linear ones (``_solve``).
_SINGULAR_SHRINKS = 5


class ArmMode(enum.Enum):
    """What the arm controller is doing this tick."""

    MOVING = "moving"
    REACHED = "reached"
    #: The position peak collapsed: no direction is free; the arm holds still.
    COLLAPSED = "collapsed"
    #: The selected step has no inverse-kinematics solution inside the limits; the arm holds.
    NO_SOLUTION = "no_solution"
    #: The goal is out of the arm's reach with the held orientation; refused.
    UNREACHABLE = "unreachable"
    #: The bound on the next step's clearance reached zero: the arm holds before a contact.
    BLOCKED = "blocked"
    #: The goal lies inside (or within the clearance of) an obstacle; refused.
    GOAL_IN_OBSTACLE = "goal_in_obstacle"


@dataclass(frozen=True, slots=True)
class ArmControlParams:
    """Tunables of the arm controller (the fields' own are in ``field`` and ``arm_angle_field``)."""

    neurons: int = SPHERE_NEURONS
    codebook_seed: int = 0
    field: FieldParams = SPHERE_FIELD
    arm_angle_field: FieldParams = PAIR_FIELD
    #: C' of eq. 6 and s'' of eq. 7, for both fields.
    target_gain: float = 2.0
    obstacle_level: float = -4.0
    #: v' of eq. 10: flange speed in free space, m/s.
    cruise_speed_mps: float = 0.2
    #: beta of eq. 11.
    speed_beta: float = 1.0
    #: Length of eq. 12's virtual step ``v dt``, m.
    virtual_step_m: float = 0.01
    #: Contacts count only up to this far along a direction (and never beyond the target), m.
    contact_horizon_m: float = 0.1
    #: Margin kept around every link: distances count from it, m.
    clearance_m: float = 0.02
    #: Joint limits are treated as this much closer, rad.
    limit_margin_rad: float = 0.05
    #: A joint limit counts (as a time-to-contact) only within this angle of it, rad: like the
    #: sensor range of section III, it keeps a far limit from blocking by extrapolation.
    limit_horizon_rad: float = 0.2
    #: Arm-angle speed at full activation, rad/s, and its virtual step, rad.
    arm_angle_speed_radps: float = 0.6
    arm_angle_step_rad: float = 0.02
    #: Within this clearance the elbow moves to increase it, m.
    influence_m: float = 0.15
    #: The arm angle the elbow returns to in free space; None: the one at the first tick.
    preferred_arm_angle_rad: float | None = None
    #: Dead bands of the arm angle's target: clearance gain (m) and angle error (rad).
    arm_angle_deadband_m: float = 1e-4
    arm_angle_deadband_rad: float = 0.01
    #: Largest Euler step as a share of tau; settling time on the first tick, in tau.
    max_step_ratio: float = 0.5
    settle_tau: float = 5.0
    #: Average the peak's directions (weighted by activation) instead of eq. 9's argmax alone.
    population_readout: bool = True
    #: A drive bus reports a position one or two periods after it was commanded (CiA 402 CSP:
    #: applied at one SYNC, measured at the next). While the measurement is within this of the
    #: last target, the next step starts from that target, so a lagging reading does not halve
    #: the speed; beyond it (the arm was stopped or pushed) it starts from the measurement, rad.
    track_target_within_rad: float = 0.05

    def __post_init__(self) -> None:
        require(self.neurons >= 12, "neurons", "an integer >= 12", self.neurons)
        require(
            self.track_target_within_rad >= 0.0,
            "track_target_within_rad",
            "an angle >= 0 (0: always start from the measurement)",
            self.track_target_within_rad,
        )
        require(self.target_gain > 0.0, "target_gain", "a positive number", self.target_gain)
        require(self.obstacle_level < 0.0, "obstacle_level", "< 0", self.obstacle_level)
        for name in (
            "cruise_speed_mps",
            "speed_beta",
            "virtual_step_m",
            "contact_horizon_m",
            "arm_angle_speed_radps",
            "arm_angle_step_rad",
        ):
            value = getattr(self, name)
            require(value > 0.0 and math.isfinite(value), name, "a positive number", value)
        for name in (
            "clearance_m",
            "limit_margin_rad",
            "limit_horizon_rad",
            "influence_m",
            "settle_tau",
        ):
            value = getattr(self, name)
            require(value >= 0.0 and math.isfinite(value), name, "a number >= 0", value)
        require(0.0 < self.max_step_ratio <= 1.0, "max_step_ratio", "(0, 1]", self.max_step_ratio)


@dataclass(slots=True)
class ArmOutput:
    """One tick's result. The arrays are the controller's own buffers: copy to keep them."""

    command: JointCommand
    mode: ArmMode
    #: Why the arm is not moving (empty while MOVING or REACHED).
    reason: str
    stimulus: FloatArray
    activation: FloatArray
    arm_angle_stimulus: FloatArray
    arm_angle_activation: FloatArray
    #: Index of the selected neuron, -1 when collapsed.
    selected_index: int
    #: Commanded flange direction (unit vector), NaN when not moving.
    direction: FloatArray
    peak_activation: float
    speed_factor: float
    distance_to_goal_m: float
    #: Smallest clearance between the arm and any obstacle at the measured configuration, m.
    min_clearance_m: float
    arm_angle_rad: float


class ArmController:
    """Neural-field reaching for a 7-DOF SRS arm (section IV)."""

    def __init__(self, params: ArmControlParams, model: ArmModel) -> None:
        self.params = params
        self.model = model
        n = params.neurons
        self.codebook = np.asarray(sphere_codebook(n, params.codebook_seed))
        self.field = NeuralField(
            params.field,
            codebook_interaction(self.codebook, params.field.kernel, SPHERE_AREA / n),
            n,
        )
        self.pair = pair_codebook()
        self.arm_angle_field = NeuralField(
            params.arm_angle_field,
            codebook_interaction(self.pair, params.arm_angle_field.kernel, PAIR_SHARE),
            2,
        )
        # Peak neighbourhoods for the population readout: within two kernel widths.
        cos_near = math.cos(2.0 * params.field.kernel.width_rad)
        self._near = (self.codebook @ self.codebook.T) >= cos_near
        self._limits = model.limits - params.limit_margin_rad
        self._target = np.empty(n)
        self._stimulus = np.empty(n)
        self._pair_target = np.empty(2)
        self._pair_stimulus = np.empty(2)
        self._last_target: FloatArray | None = None
        self._rotation: FloatArray | None = None
        self._branch: IntArray | None = None
        self._preferred: float | None = None
        self._fresh = True
        self._checked_goal: ArmGoal | None = None
        self._checked_obstacles: Obstacles | None = None
        self._refusal_result: tuple[ArmMode, str] | None = None
        #: The compiled kernels (``nfdrive.compiled``) for the kinematics, or None: numpy.
        self.kernels = compiled.kernels()

    def use_kernels(self, kernels: Kernels | None) -> None:
        """Run on these compiled kernels, or on numpy alone (None): for the tests and the
        benchmark, which compare both paths (the same results bit for bit)."""
        self.kernels = kernels
        self.field.kernels = kernels
        self.arm_angle_field.kernels = kernels

    def reset(self) -> None:
        """Forget the peaks, the held orientation, branch and preferred arm angle."""
        self.field.reset()
        self.arm_angle_field.reset()
        self._rotation = None
        self._branch = None
        self._preferred = None
        self._fresh = True
        self._checked_goal = None
        self._checked_obstacles = None
        self._last_target = None

    # -- the tick ---------------------------------------------------------------------------
    def update(
        self, observation: ArmObservation, goal: ArmGoal, now_ns: int, period_s: float
    ) -> ArmOutput:
        """One control tick; ``period_s`` is the time since the previous tick."""
        del now_ns  # time-invariant; the loop owns the clock
        p = self.params
        model = self.model
        q0 = np.asarray(observation.positions_rad, dtype=np.float64)
        last = self._last_target
        if last is not None and float(np.max(np.abs(q0 - last))) <= p.track_target_within_rad:
            q0 = last
        obstacles = observation.obstacles
        now = forward_kinematics(model, q0, kernels=self.kernels)
        psi0 = float(now.arm_angle_rad)
        if self._rotation is None:
            self._rotation = now.rotation.copy()
            self._branch = branch_of(q0)
            self._preferred = (
                psi0 if p.preferred_arm_angle_rad is None else p.preferred_arm_angle_rad
            )
        rotation = self._rotation
        branch = self._branch
        assert branch is not None
        assert self._preferred is not None
        p0 = now.position_m
        to_goal = goal.position_m - p0
        distance = _norm(to_goal)
        pairs0 = link_clearances(model, now.points_m, obstacles, kernels=self.kernels)
        pairs0 -= p.clearance_m
        clearance0 = float(pairs0.min()) + p.clearance_m if pairs0.size else math.inf

        # Candidates: the flange stepped along every direction, then the arm angle +- a step.
        n = p.neurons
        step = p.virtual_step_m
        positions = np.empty((n + 2, 3))
        np.multiply(self.codebook, step, out=positions[:n])
        positions[:n] += p0
        positions[n:] = p0
        angles = np.full(n + 2, psi0)
        angles[n] += p.arm_angle_step_rad
        angles[n + 1] -= p.arm_angle_step_rad
        candidates = inverse_kinematics(
            model, positions, rotation, angles, branch, kernels=self.kernels
        )
        dt_virtual = step / p.cruise_speed_mps
        dt_arm = p.arm_angle_step_rad / p.arm_angle_speed_radps
        # Eq. 15, limited like section III's sensor range: extrapolating the distance far
        # along a direction would block nearly a hemisphere around any obstacle.
        t_target = min(distance, p.contact_horizon_m) / p.cruise_speed_mps
        keep = self._relevant(now.points_m, candidates, pairs0, t_target, dt_virtual, dt_arm)
        near = obstacles.select(keep)
        pairs = link_clearances(model, candidates.points_m, near, kernels=self.kernels)
        pairs = pairs - p.clearance_m
        flat = pairs.reshape(n + 2, -1)
        near0 = pairs0[:, keep].reshape(-1)
        contact = self._contact_times(near0, flat, q0, candidates.joints, dt_virtual)
        contact[~candidates.valid] = 0.0

        target_stimulus(self.codebook, to_goal, p.target_gain, out=self._target)
        blocked = contact_blocked(contact[:n], t_target)
        apply_obstacles(self._target, blocked, p.obstacle_level, out=self._stimulus)
        arm_sign = self._arm_angle_target(flat, pairs0, psi0)
        self._pair_target.fill(0.5 * p.target_gain)
        if arm_sign != 0:
            target_stimulus(
                self.pair, np.array([float(arm_sign)]), p.target_gain, self._pair_target
            )
        # The arm angle's contact time is measured in its own virtual step of time.
        arm_contact = contact[n:] * (dt_arm / dt_virtual)
        apply_obstacles(
            self._pair_target,
            contact_blocked(arm_contact, t_target),
            p.obstacle_level,
            out=self._pair_stimulus,
        )

        self._step_fields(period_s)
        selection = select(self.field.activation)
        factor = speed_factor(selection, p.speed_beta)
        arm_selection = select(self.arm_angle_field.activation)
        arm_factor = speed_factor(arm_selection, p.speed_beta)

        def output(mode: ArmMode, reason: str, q: FloatArray, direction: FloatArray) -> ArmOutput:
            self._last_target = np.array(q, dtype=np.float64)
            return ArmOutput(
                command=JointCommand(q),
                mode=mode,
                reason=reason,
                stimulus=self._stimulus,
                activation=self.field.activation,
                arm_angle_stimulus=self._pair_stimulus,
                arm_angle_activation=self.arm_angle_field.activation,
                selected_index=selection.index,
                direction=direction,
                peak_activation=selection.peak,
                speed_factor=factor,
                distance_to_goal_m=distance,
                min_clearance_m=clearance0,
                arm_angle_rad=psi0,
            )

        hold = q0.copy()
        none = np.full(3, np.nan)
        if goal is not self._checked_goal or obstacles is not self._checked_obstacles:
            # The goal's checks cost as much as a tenth of a tick: only when something changed.
            self._refusal_result = self._refusal(goal, rotation, obstacles)
            self._checked_goal, self._checked_obstacles = goal, obstacles
        refusal = self._refusal_result
        if refusal is not None:
            return output(refusal[0], refusal[1], hold, none)
        if distance <= goal.tolerance_m:
            return output(ArmMode.REACHED, "", hold, none)
        if selection.collapsed:
            return output(ArmMode.COLLAPSED, "no free direction: the peak collapsed", hold, none)

        direction = self._direction(selection.index, to_goal, blocked)
        flange_step = min(p.cruise_speed_mps * factor * period_s, distance)
        arm_step = 0.0
        if arm_sign != 0 and not arm_selection.collapsed:
            arm_step = float(self.pair[arm_selection.index, 0]) * p.arm_angle_speed_radps
            arm_step *= arm_factor * period_s
            if self._preferred_mode(pairs0):
                # Returning to the preferred angle: never past it.
                limit = abs(self._preferred - psi0)
                arm_step = math.copysign(min(abs(arm_step), limit), arm_step)
        solution = self._solve(q0, p0, direction * flange_step, psi0, arm_step, period_s)
        if solution is None:
            return output(
                ArmMode.NO_SOLUTION,
                "no inverse-kinematics solution inside the joint limits for the next step",
                hold,
                none,
            )
        # Last guard, cheap and conservative: a link's clearance drops by at most the motion
        # of its end points, so this step cannot touch anything while the bound stays > 0.
        moved = _lengths(solution.points_m - now.points_m)
        link_moved = np.maximum(moved[:-1], moved[1:])
        if pairs0.size and float((pairs0 + p.clearance_m - link_moved[:, None]).min()) <= 0.0:
            return output(ArmMode.BLOCKED, "the next step could touch an obstacle", hold, none)
        return output(ArmMode.MOVING, "", np.asarray(solution.joints, dtype=np.float64), direction)

    # -- pieces -------------------------------------------------------------------------------
    def _contact_times(
        self,
        pairs0: FloatArray,
        pairs: FloatArray,
        q0: FloatArray,
        joints: FloatArray,
        dt_s: float,
    ) -> FloatArray:
        """Eq. 14 per candidate: the earliest contact of any link-obstacle pair or joint limit."""
        limits = self._limits
        # A joint limit is an obstacle at angular distance limit -+ q: both sides per joint.
        room0 = np.concatenate([limits - q0, limits + q0])
        # Linear extrapolation over a large angle says little: only near limits count (the
        # others never give the earliest contact, so they are not computed at all).
        near = room0 <= self.params.limit_horizon_rad
        contact: FloatArray = np.full(joints.shape[0], np.inf)
        if near.any():
            room = np.concatenate([limits - joints, limits + joints], axis=-1)
            np.minimum(
                contact, time_to_contact(room0[near], room[:, near], dt_s).min(axis=-1), out=contact
            )
        if pairs.shape[-1]:
            np.minimum(contact, time_to_contact(pairs0, pairs, dt_s).min(axis=-1), out=contact)
        return contact

    def _relevant(
        self,
        points0: FloatArray,
        candidates: IKSolution,
        pairs0: FloatArray,
        t_target: float,
        dt_virtual: float,
        dt_arm: float,
    ) -> BoolArray:
        """``(M,)``: the obstacles that can block some candidate (the paper skips obstacles
        farther than the nearest one to save time; this keeps every one that matters).

        A link's clearance changes by at most the largest motion of its end points, ``delta``,
        so eq. 16 can block only where ``d0 < delta t_target / dt``; the nearest obstacles
        within ``influence_m`` are kept too, for the arm angle's clearance gradient.
        """
        n = self.params.neurons
        step = candidates.points_m - points0
        moved2 = np.add.reduce(step * step, axis=-1)  # (K, 5) squared motions of the points
        moved2 *= candidates.valid[:, None]
        # The largest motion of each point over the position steps and over the arm-angle
        # steps, then of each link's end points: the maxima first, the roots of 2 x 5 values
        # after (the same numbers, as the root is monotonic).
        most = np.sqrt(np.array([moved2[:n].max(axis=0), moved2[n:].max(axis=0)]))  # (2, 5)
        link_moved = np.maximum(most[:, :-1], most[:, 1:])  # (2, 4)
        reach = np.maximum(
            link_moved[0] * (t_target / dt_virtual), link_moved[1] * (t_target / dt_arm)
        )
        keep: BoolArray = np.logical_or.reduce(pairs0 < reach[:, None], axis=0)
        keep |= pairs0.min(axis=0, initial=np.inf) < self.params.influence_m
        return keep

    def _preferred_mode(self, pairs0: FloatArray) -> bool:
        """True when no obstacle is within the influence distance of the arm."""
        return pairs0.size == 0 or float(pairs0.min()) >= self.params.influence_m

    def _arm_angle_target(self, pairs: FloatArray, pairs0: FloatArray, psi0: float) -> int:
        """The side (+1, -1) the elbow should move to, 0 for none (within the dead band)."""
        p = self.params
        if self._preferred_mode(pairs0):
            assert self._preferred is not None
            error = self._preferred - psi0
            return 0 if abs(error) < p.arm_angle_deadband_rad else int(math.copysign(1, error))
        n = p.neurons
        if pairs.shape[-1] == 0:
            return 0
        gain = float(pairs[n].min() - pairs[n + 1].min())
        return 0 if abs(gain) < p.arm_angle_deadband_m else int(math.copysign(1, gain))

    def _step_fields(self, period_s: float) -> None:
        p = self.params
        duration_s = period_s
        if self._fresh:
            duration_s += p.settle_tau * p.field.tau_s
            self._fresh = False
        tau = min(p.field.tau_s, p.arm_angle_field.tau_s)
        substeps = max(1, math.ceil(duration_s / (p.max_step_ratio * tau)))
        for _ in range(substeps):
            self.field.step(self._stimulus, duration_s / substeps)
            self.arm_angle_field.step(self._pair_stimulus, duration_s / substeps)

    def _direction(self, index: int, to_goal: FloatArray, blocked: BoolArray) -> FloatArray:
        """Eq. 9's direction, refined below the codebook's resolution.

        When the neuron nearest the target direction belongs to the active peak and neither it
        nor its two next neighbours is blocked, the peak stands for the target direction itself
        (the maximum of eq. 6 within the peak): the flange moves straight at the target.
        Otherwise the direction is the mean over the top of the peak, weighted by activation.
        """
        winner: FloatArray = self.codebook[index].copy()
        if not self.params.population_readout:
            return winner
        u = self.field.activation
        towards = self.codebook @ to_goal
        nearest = np.argpartition(-towards, 3)[:3]
        best = nearest[np.argmax(towards[nearest])]
        if u[best] >= 0.0 and self._near[index, best] and not bool(blocked[nearest].any()):
            return to_goal / _norm(to_goal)
        top = 0.5 * float(u[index])
        weights = np.where(self._near[index] & (u > top), u - top, 0.0)
        mean = weights @ self.codebook
        norm = _norm(mean)
        # A degenerate peak (weights cancel) falls back to the winner itself.
        return mean / norm if norm > 1e-9 else winner

    def _solve(
        self,
        q0: FloatArray,
        p0: FloatArray,
        flange_step: FloatArray,
        psi0: float,
        arm_step: float,
        period_s: float,
    ) -> IKSolution | None:
        """Joint targets for the step, scaled down to the velocity limits; None if none fits."""
        model = self.model
        rotation = self._rotation
        branch = self._branch
        assert rotation is not None
        assert branch is not None
        max_step = model.velocity_limits * period_s
        for arm in (arm_step, 0.0):
            scale = 1.0
            for attempt in range(3 + _SINGULAR_SHRINKS):
                sol = inverse_kinematics(
                    model,
                    p0 + scale * flange_step,
                    rotation,
                    psi0 + scale * arm,
                    branch,
                    kernels=self.kernels,
                )
                if not bool(sol.valid):
                    break
                ratio = float(np.max(np.abs(sol.joints - q0) / max_step))
                if ratio <= 1.0:
                    return sol
                # Joint motion is nearly linear in a small step: shrink it to the limit. Near
                # the stretched elbow's singularity it grows as the step's square root, and a
                # linear shrink only takes the ratio to its root (3.2, 1.8, 1.3, 1.16, ...: the
                # arm stood still for good, "no solution", a valid slower step at hand): after
                # three linear shrinks, by the ratio's square.
                scale /= ratio * 1.001 if attempt < 3 else ratio * ratio * 1.01
            if arm == 0.0:
                break
        return None

    def _refusal(
        self, goal: ArmGoal, rotation: FloatArray, obstacles: Obstacles
    ) -> tuple[ArmMode, str] | None:
        """A reason to refuse the goal before moving, or None."""
        model = self.model
        target = goal.position_m
        wrist = target - model.d_wf_m * rotation[:, 2]
        span = float(np.linalg.norm(wrist - model.shoulder_m))
        if span > model.reach_m or span < abs(model.d_se_m - model.d_ew_m):
            return (
                ArmMode.UNREACHABLE,
                f"goal out of reach: the wrist would be {span:.3f} m from the shoulder, "
                f"reach {model.reach_m:.3f} m",
            )
        clear = float(point_clearance(target, obstacles)) - model.link_radii_m[3]
        if clear <= self.params.clearance_m:
            return (
                ArmMode.GOAL_IN_OBSTACLE,
                f"goal inside an obstacle (clearance {clear:.3f} m)",
            )
        return None


def _norm(vector: FloatArray) -> float:
    """``np.linalg.norm`` of one vector (the same dot product and root), without its cost."""
    return math.sqrt(float(vector.dot(vector)))


def _lengths(vectors: FloatArray) -> FloatArray:
    """``np.linalg.norm(vectors, axis=-1)`` (the same sum, in the same order)."""
    out: FloatArray = np.sqrt(np.add.reduce(vectors * vectors, axis=-1))
    return out
