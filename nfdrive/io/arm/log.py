"""An arm run's log, both ways: what the recorder writes (run header and scene once, then links,
flange, frames, joints, state and the field every tick, and the sphere field on a sphere around
the flange every tick or, for a loop faster than ``VIEW_RATE_HZ``, at that rate) and what
reading it gives back (:class:`ArmLogData`: arrays over its ticks, each tick also as its
record)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from nfdrive.errors import LogError
from nfdrive.interfaces import ArmGoal, FloatArray
from nfdrive.io.arm.records import (
    ArmRunHeader,
    ArmTickRecord,
    arm_field_message,
    arm_run_header_message,
    arm_scene_message,
    arm_state_message,
    decode_arm_run_header,
    decode_arm_tick,
    flange_message,
    joints_message,
    links_scene,
    tf_message,
)
from nfdrive.io.arm.schemas import ARM_CHANNELS, ArmLogMode, ArmTopic
from nfdrive.io.foxglove import pose, pose_bytes, ring_cloud, ring_points
from nfdrive.io.health import LoopHealth, health_columns
from nfdrive.io.layouts import IntArray, LogLayout, LogParts, RunLog, ViewRate
from nfdrive.io.messages import WORLD_FRAME, Message

__all__ = ["ArmLayout", "ArmLogData"]

#: Radius of the sphere around the flange that shows the sphere field (activation and stimulus),
#: one point per neuron at its movement direction, m.
FIELD_SPHERE_M = 0.15


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class ArmLogData(RunLog[ArmRunHeader]):
    """An arm log as arrays over its ``T`` complete ticks, in time order.

    Shapes: joint arrays ``(T, 7)``, ``points_m`` ``(T, 5, 3)`` (base, shoulder, elbow, wrist,
    flange), ``flange_rotation`` ``(T, 3, 3)``, field arrays ``(T, N)`` with ``N`` the header's
    codebook size, arm-angle arrays ``(T, 2)``, ``direction`` ``(T, 3)`` (nan when not moving);
    the rest ``(T,)``.
    """

    positions_rad: FloatArray
    command_rad: FloatArray
    points_m: FloatArray
    flange_rotation: FloatArray
    arm_angle_rad: FloatArray
    activation: FloatArray
    stimulus: FloatArray
    arm_angle_activation: FloatArray
    arm_angle_stimulus: FloatArray
    selected_index: IntArray
    direction: FloatArray
    peak_activation: FloatArray
    speed_factor: FloatArray
    mode: tuple[ArmLogMode, ...]
    reason: tuple[str, ...]
    distance_to_goal_m: FloatArray
    min_clearance_m: FloatArray
    #: Age of the joint positions at each tick (0 in older logs, which did not record it).
    positions_age_ns: IntArray
    #: ``(T, 3)`` goal and ``(T,)`` tolerance each tick aimed at (nan where the state has none,
    #: as in older logs: the header's; see :meth:`goal_at`).
    goal_m: FloatArray
    goal_tolerance_m: FloatArray
    #: Whether the driver delivered the tick's joint positions (True in older logs).
    observed: npt.NDArray[np.bool_]

    @property
    def flange_m(self) -> FloatArray:
        """``(T, 3)`` flange positions."""
        out: FloatArray = self.points_m[:, -1, :]
        return out

    def goal_at(self, i: int) -> ArmGoal:
        """The goal the ``i``-th tick aimed at (the header's where the state names none)."""
        if math.isnan(self.goal_tolerance_m[i]):
            x, y, z = self.header.goal_m
            return ArmGoal(x, y, z, self.header.goal_tolerance_m)
        x, y, z = (float(v) for v in self.goal_m[i])
        return ArmGoal(x, y, z, float(self.goal_tolerance_m[i]))

    def record(self, index: int) -> ArmTickRecord:
        """The ``index``-th complete tick (0-based position, not tick number) as a record."""
        i = range(self.ticks)[index]
        return ArmTickRecord(
            tick=int(self.tick[i]),
            stamp_ns=int(self.stamp_ns[i]),
            positions_rad=self.positions_rad[i],
            command_rad=self.command_rad[i],
            points_m=self.points_m[i],
            flange_rotation=self.flange_rotation[i],
            arm_angle_rad=float(self.arm_angle_rad[i]),
            activation=self.activation[i],
            stimulus=self.stimulus[i],
            arm_angle_activation=self.arm_angle_activation[i],
            arm_angle_stimulus=self.arm_angle_stimulus[i],
            selected_index=int(self.selected_index[i]),
            direction=self.direction[i],
            peak_activation=float(self.peak_activation[i]),
            speed_factor=float(self.speed_factor[i]),
            mode=self.mode[i],
            reason=self.reason[i],
            distance_to_goal_m=float(self.distance_to_goal_m[i]),
            min_clearance_m=float(self.min_clearance_m[i]),
            positions_age_ns=int(self.positions_age_ns[i]),
            goal=None if math.isnan(self.goal_tolerance_m[i]) else self.goal_at(i),
            observed=bool(self.observed[i]),
            **self.health_at(i),
        )


class ArmLayout(LogLayout[ArmRunHeader, ArmTickRecord]):
    """The 7-DOF arm: run header and scene, then links, flange, joints, state and field."""

    channels = ARM_CHANNELS
    record_type = ArmTickRecord
    log_type = ArmLogData
    run_topic = ArmTopic.RUN.value
    header_name = "nfdrive arm run header"
    tick_topics = (ArmTopic.STATE.value, ArmTopic.FIELD.value, ArmTopic.JOINTS.value)
    # SceneUpdate and PoseInFrame carry no tick: they are matched by (log time, sequence).
    stamp_topics = (ArmTopic.LINKS.value, ArmTopic.FLANGE.value)
    required = (*tick_topics, *stamp_topics)

    def __init__(self, header: ArmRunHeader) -> None:
        super().__init__(header)
        codebook = np.asarray(header.codebook, dtype=np.float64)
        self._sphere = ring_points(FIELD_SPHERE_M * codebook)
        self._view = ViewRate(header.rate_hz)

    def start_messages(self) -> list[tuple[str, Message]]:
        """Run header and the static scene (obstacles, goal)."""
        header = self.header
        return [
            (ArmTopic.RUN, arm_run_header_message(header)),
            (ArmTopic.SCENE, arm_scene_message(header, header.start_stamp_ns)),
        ]

    def tick_messages(self, record: ArmTickRecord) -> list[tuple[str, Message | bytes]]:
        """Links, flange, frames, joints, state, the field's sphere, the field (last, as in
        every layout). The sphere is for Foxglove alone (reading takes the values from the
        field, exactly): for a loop faster than ``VIEW_RATE_HZ`` only when the view is due
        (:class:`~nfdrive.io.layouts.ViewRate`)."""
        messages: list[tuple[str, Message | bytes]] = [
            (ArmTopic.LINKS, links_scene(record, self.header.model)),
            (ArmTopic.FLANGE, flange_message(record)),
            (ArmTopic.TF, tf_message(record)),
            (ArmTopic.JOINTS, joints_message(record)),
            (ArmTopic.STATE, arm_state_message(record)),
        ]
        if self._view.due(record.stamp_ns):
            sphere = ring_cloud(
                record.stamp_ns,
                WORLD_FRAME,
                pose_bytes(pose(record.points_m[-1])),
                self._sphere,
                record.activation,
                record.stimulus,
            )
            messages.append((ArmTopic.SPHERE, sphere))
        messages.append((ArmTopic.FIELD, arm_field_message(record)))
        return messages

    decode_header = staticmethod(decode_arm_run_header)

    @classmethod
    def assemble(cls, parts: LogParts[ArmRunHeader]) -> ArmLogData:
        """Every tick decoded to its record, then stacked."""
        path, header = parts.path, parts.header
        records = [
            decode_arm_tick(
                tick[ArmTopic.STATE],
                tick[ArmTopic.FIELD],
                tick[ArmTopic.JOINTS],
                tick[ArmTopic.LINKS],
                tick[ArmTopic.FLANGE],
            )
            for tick in parts.ticks
        ]
        width = len(header.codebook)
        health: list[LoopHealth] = list(records)
        goals = [r.goal for r in records]
        return ArmLogData(
            **parts.common(),
            tick=_ints([r.tick for r in records]),
            stamp_ns=_ints([r.stamp_ns for r in records]),
            positions_rad=_stack([r.positions_rad for r in records], (7,), path, "joint"),
            command_rad=_stack([r.command_rad for r in records], (7,), path, "command"),
            points_m=_stack([r.points_m for r in records], (5, 3), path, "points"),
            flange_rotation=_stack([r.flange_rotation for r in records], (3, 3), path, "rotation"),
            arm_angle_rad=_floats([r.arm_angle_rad for r in records]),
            activation=_stack([r.activation for r in records], (width,), path, "activation"),
            stimulus=_stack([r.stimulus for r in records], (width,), path, "stimulus"),
            arm_angle_activation=_stack([r.arm_angle_activation for r in records], (2,), path, "a"),
            arm_angle_stimulus=_stack([r.arm_angle_stimulus for r in records], (2,), path, "s"),
            selected_index=_ints([r.selected_index for r in records]),
            direction=_stack([r.direction for r in records], (3,), path, "direction"),
            peak_activation=_floats([r.peak_activation for r in records]),
            speed_factor=_floats([r.speed_factor for r in records]),
            mode=tuple(ArmLogMode(r.mode) for r in records),
            reason=tuple(r.reason for r in records),
            distance_to_goal_m=_floats([r.distance_to_goal_m for r in records]),
            min_clearance_m=_floats([r.min_clearance_m for r in records]),
            positions_age_ns=_ints([r.positions_age_ns for r in records]),
            goal_m=_stack(
                [np.full(3, np.nan) if g is None else g.position_m for g in goals],
                (3,),
                path,
                "goal",
            ),
            goal_tolerance_m=_floats([math.nan if g is None else g.tolerance_m for g in goals]),
            observed=np.asarray([r.observed for r in records], dtype=bool),
            **health_columns(health),
        )


def _stack(rows: Sequence[FloatArray], shape: tuple[int, ...], path: str, what: str) -> FloatArray:
    if not rows:
        return np.zeros((0, *shape))
    try:
        return np.stack(rows)
    except ValueError:
        raise LogError(f"{path!r}: {what} rows change length between ticks") from None


def _floats(values: Sequence[float]) -> FloatArray:
    return np.asarray(values, dtype=np.float64)


def _ints(values: Sequence[int]) -> IntArray:
    return np.asarray(values, dtype=np.int64)
