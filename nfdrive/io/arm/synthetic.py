"""A synthetic arm run for tests, benchmarks and examples of the arm log format.

The joints move linearly from one configuration to another; everything else follows from the
forward kinematics: link points, flange orientation, arm angle, distance to the goal (the
flange at the last configuration) and clearance to a few obstacles. The field is a bump around
the codebook direction nearest to the flange's motion. Deterministic for a seed.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from nfdrive.interfaces import FloatArray
from nfdrive.io.arm.records import ArmRunHeader, ArmTickRecord
from nfdrive.io.arm.schemas import ArmLogMode
from nfdrive.io.messages import ClockKind
from nfdrive.kinematics.arm import IIWA14, forward_kinematics
from nfdrive.kinematics.geometry import Obstacles, min_clearance

__all__ = [
    "SYNTHETIC_END_RAD",
    "SYNTHETIC_START_RAD",
    "synthetic_arm_header",
    "synthetic_arm_ticks",
]

_NS_PER_S = 1_000_000_000
#: Start and end configuration of the synthetic run.
SYNTHETIC_START_RAD = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0])
SYNTHETIC_END_RAD = np.array([0.9, 0.9, 0.2, -1.0, 0.1, 0.6, 0.3])
#: Reason given on the blocked ticks of ``synthetic_arm_ticks(blocked=...)``.
BLOCKED_REASON = "clearance bound of the next step reached zero"


def _unit_rows(rows: FloatArray) -> FloatArray:
    out: FloatArray = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    return out


def synthetic_arm_header(
    *,
    neurons: int = 114,
    rate_hz: float = 100.0,
    start_stamp_ns: int = 0,
    clock: ClockKind = ClockKind.VIRTUAL,
    seed: int = 7,
) -> ArmRunHeader:
    """An iiwa 14 among a sphere, a capsule and a tilted box; a random unit codebook."""
    rng = np.random.default_rng(seed)
    tilt = math.radians(30.0)
    rotation = np.array(
        [[math.cos(tilt), -math.sin(tilt), 0.0], [math.sin(tilt), math.cos(tilt), 0.0], [0, 0, 1]]
    )
    obstacles = Obstacles(
        spheres=np.array([[0.55, 0.35, 0.9, 0.08]]),
        capsules=np.array([[0.6, -0.4, 0.2, 0.6, -0.4, 0.8, 0.05]]),
        box_centres=np.array([[0.1, 0.85, 0.3]]),
        box_half_extents=np.array([[0.1, 0.15, 0.3]]),
        box_rotations=rotation[None],
    )
    goal = forward_kinematics(IIWA14, SYNTHETIC_END_RAD).position_m
    return ArmRunHeader(
        robot_id="synthetic-arm",
        rate_hz=rate_hz,
        clock=clock,
        config_toml='[robot]\nid = "synthetic-arm"\n',
        model=IIWA14,
        obstacles=obstacles,
        goal_m=(float(goal[0]), float(goal[1]), float(goal[2])),
        goal_tolerance_m=0.01,
        codebook=_unit_rows(rng.normal(size=(neurons, 3))),
        start_stamp_ns=start_stamp_ns,
    )


def synthetic_arm_ticks(
    header: ArmRunHeader,
    count: int,
    *,
    hold: int = 5,
    blocked: range | None = None,
) -> Iterator[ArmTickRecord]:
    """``count`` ticks: moving for ``count - hold``, then ``reached``; ticks in ``blocked``
    hold with mode ``blocked`` (the joints stand still there)."""
    model, codebook = header.model, header.codebook
    moving = max(count - hold, 1)
    goal = np.asarray(header.goal_m)
    period_ns = round(_NS_PER_S / header.rate_hz)
    share = 0.0
    previous_flange: FloatArray | None = None
    for tick in range(count):
        is_blocked = blocked is not None and tick in blocked
        if not is_blocked:
            share = min(tick / (moving - 1), 1.0) if moving > 1 else 1.0
        joints = SYNTHETIC_START_RAD + share * (SYNTHETIC_END_RAD - SYNTHETIC_START_RAD)
        pose = forward_kinematics(model, joints)
        flange = pose.position_m
        motion = goal - flange if previous_flange is None else flange - previous_flange
        previous_flange = flange
        norm = float(np.linalg.norm(motion))
        heading = motion / norm if norm > 1e-12 else np.array([0.0, 0.0, 1.0])
        cosines = codebook @ heading
        activation = 2.0 * np.exp(4.0 * (cosines - 1.0)) - 1.0
        stimulus = np.exp(3.0 * (cosines - 1.0))
        distance = float(np.linalg.norm(goal - flange))
        if is_blocked:
            mode, reason = ArmLogMode.BLOCKED, BLOCKED_REASON
        elif tick >= moving - 1:
            mode, reason = ArmLogMode.REACHED, "goal reached"
        else:
            mode, reason = ArmLogMode.MOVING, ""
        selected = int(np.argmax(activation)) if mode is ArmLogMode.MOVING else -1
        direction = codebook[selected] if selected >= 0 else np.full(3, np.nan)
        yield ArmTickRecord(
            tick=tick,
            stamp_ns=header.start_stamp_ns + tick * period_ns,
            positions_rad=joints,
            command_rad=joints if mode is not ArmLogMode.MOVING else joints + 0.001,
            points_m=pose.points_m,
            flange_rotation=pose.rotation,
            arm_angle_rad=float(pose.arm_angle_rad),
            activation=activation,
            stimulus=stimulus,
            arm_angle_activation=np.array([-0.5, 0.4]),
            arm_angle_stimulus=np.array([0.0, 0.2]),
            selected_index=selected,
            direction=direction,
            peak_activation=float(activation.max()),
            speed_factor=0.0 if selected < 0 else 0.8,
            mode=mode,
            reason=reason,
            distance_to_goal_m=distance,
            min_clearance_m=float(min_clearance(model, pose.points_m, header.obstacles)),
            period_ns=0 if tick == 0 else period_ns,
            compute_ns=250_000,
            overruns=0,
        )
