"""Replay of an arm's log: the logged joint positions fed, tick by tick, to the arm controller
the service runs (:class:`~nfdrive.control.ArmController`, as
:meth:`nfdrive.kinds.arm.ArmKind.make_controller` builds it), with the arm model, obstacles
and goal the log's header records.

What a tick of the arm service takes in, and where the log holds it: the measured joint
positions (``/nfdrive/arm/joints``), their age (state ``positions_age_ns``: the stale-data
rule), the obstacles (static: the header's, as every arm driver reports them), the goal of the
tick (state ``goal``; the header's in older logs), the tick's stamp and measured period, the
simulator's collision flag (mode ``collided``), and the operator's inputs as events (``goal``
and ``driver_restarted`` reset the controller, ``params`` sets tunables). A fault, a
collision, the e-stop and a stop hold the last command (modes ``fault``, ``collided``,
``estop``, ``stopped``), taken from the log. A tick whose read failed (``observed`` false) did
not run the controller: the service recorded its last tick again. Open loop, as for the mobile
base.
"""

from __future__ import annotations

import csv
import dataclasses
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nfdrive.control import ArmController, ArmControlParams
from nfdrive.errors import ConfigError, LogError
from nfdrive.interfaces import ArmObservation, FloatArray, JointCommand
from nfdrive.io.arm.log import ArmLogData
from nfdrive.io.arm.schemas import ArmLogMode
from nfdrive.io.layouts import IntArray
from nfdrive.io.messages import EventRecord
from nfdrive.replay.compare import (
    abs_stats,
    agree_within,
    log_section,
    mode_changes,
    tolerance_for,
)
from nfdrive.replay.config import (
    Edits,
    apply_edits,
    base_dir,
    inputs_by_stamp,
    params_change,
    recorded_table,
)
from nfdrive.runtime.config import ServiceConfig
from nfdrive.schema import Where, parse_dataclass

__all__ = ["ArmSettings", "ArmTrace", "arm_settings", "replay_arm", "replay_arm_log"]

#: Modes the arm service imposes whatever the controller says (taken from the log).
HELD = (
    ArmLogMode.COLLIDED,
    ArmLogMode.FAULT,
    ArmLogMode.ESTOP,
    ArmLogMode.STOPPED,
    ArmLogMode.IDLE,
)
SECTIONS = ("controller", "service")


@dataclass(frozen=True, slots=True)
class ArmSettings:
    """What the arm controller is built from (the arm model is the log's)."""

    service: ServiceConfig
    controller: ArmControlParams
    origin: str


def arm_settings(data: ArmLogData, edits: Edits) -> ArmSettings:
    """The log's own settings with ``edits`` applied (``--planner`` has no meaning here)."""
    if edits.planner is not None:
        raise ConfigError("--planner: an arm log has one controller (paper or plus are planar)")
    header = data.header
    table, origin = recorded_table(header.effective_config, header.config_toml, data.path)
    table = apply_edits(table, edits, sections=SECTIONS, where=origin)
    where = Where("--set" if edits.any else origin, base_dir())
    return ArmSettings(
        service=parse_dataclass(ServiceConfig, table.get("service", {}), where.child("service")),
        controller=parse_dataclass(
            ArmControlParams, table.get("controller", {}), where.child("controller")
        ),
        origin=origin,
    )


@dataclass(frozen=True, slots=True, eq=False)
class ArmTrace:
    """What an arm controller commanded, per tick."""

    command_rad: FloatArray
    mode: tuple[ArmLogMode, ...]
    selected_index: IntArray
    direction: FloatArray
    peak_activation: FloatArray
    activation: FloatArray
    arm_angle_activation: FloatArray


def logged_arm_trace(data: ArmLogData) -> ArmTrace:
    """The log's own commands as a trace."""
    return ArmTrace(
        command_rad=data.command_rad,
        mode=data.mode,
        selected_index=data.selected_index,
        direction=data.direction,
        peak_activation=data.peak_activation,
        activation=data.activation,
        arm_angle_activation=data.arm_angle_activation,
    )


def _apply(event: EventRecord, controller: ArmController, paused: bool) -> bool:
    """What the service and the arm's kind do to the controller for an input event (see
    ``Service._apply``, ``_reset``, ``_move_on``, ``ArmKind.restarted`` and ``resumed``);
    returns whether the service is paused (``cmd/stop`` or ``cmd/reset``) after it."""
    if event.kind in ("goal", "resume"):
        if paused or event.kind == "goal":
            controller.reset()  # a new goal; or moving on after a stop, from where the arm is
        return False
    if event.kind == "params":
        controller.params = dataclasses.replace(controller.params, **params_change(event.detail))
    elif event.kind == "driver_restarted":
        controller.reset()
    elif event.kind in ("stop", "reset"):
        return True
    return paused


def replay_arm(data: ArmLogData, settings: ArmSettings) -> ArmTrace:
    """Feed every tick of ``data`` to an arm controller built from ``settings``."""
    header = data.header
    controller = ArmController(settings.controller, header.model)
    inputs = inputs_by_stamp(data.events)
    applied: set[int] = set()
    count = data.ticks
    commands = np.zeros((count, 7))
    selected = np.full(count, -1, dtype=np.int64)
    direction = np.full((count, 3), np.nan)
    peak = np.full(count, np.nan)
    activation = np.full((count, len(controller.codebook)), np.nan)
    arm_angle = np.full((count, 2), np.nan)
    modes: list[ArmLogMode] = []
    hold: JointCommand | None = None
    paused = False
    obstacles = header.obstacles  # one object, as a driver hands it every tick
    for i in range(count):
        now = int(data.stamp_ns[i])
        logged = data.mode[i]
        if now not in applied:
            applied.add(now)
            for event in inputs.get(now, ()):
                paused = _apply(event, controller, paused)
                if event.kind == "driver_restarted":
                    hold = None  # the drives hold where they stand (ArmKind.restarted)
        if not data.observed[i]:
            # The read failed: nothing ran; the service recorded its last tick again, holding.
            if hold is None:
                raise LogError(f"{data.path}: tick {int(data.tick[i])}: held without a tick before")
            modes.append(ArmLogMode.FAULT)
            commands[i] = hold.positions_rad
            for column in (selected, direction, peak, activation, arm_angle):
                column[i] = column[i - 1]
            continue
        observation = ArmObservation(
            stamp_ns=now,
            positions_rad=data.positions_rad[i],
            positions_stamp_ns=now - int(data.positions_age_ns[i]),
            obstacles=obstacles,
            collided=logged is ArmLogMode.COLLIDED,
        )
        if hold is None:
            hold = JointCommand(observation.positions_rad.copy())
        out = controller.update(observation, data.goal_at(i), now, int(data.period_ns[i]) / 1e9)
        if logged in HELD:
            command, mode = hold, logged
        else:
            command, mode = out.command, ArmLogMode(out.mode.value)
        hold = JointCommand(np.array(command.positions_rad, dtype=np.float64))
        modes.append(mode)
        commands[i] = command.positions_rad
        selected[i] = out.selected_index
        direction[i] = out.direction
        peak[i] = out.peak_activation
        activation[i] = out.activation
        arm_angle[i] = out.arm_angle_activation
    return ArmTrace(commands, tuple(modes), selected, direction, peak, activation, arm_angle)


def replay_arm_log(data: ArmLogData, edits: Edits, out_dir: Path) -> dict[str, Any]:
    """Replay, compare and write ``difference.csv``; returns the summary."""
    logged_settings = arm_settings(data, Edits())
    settings = arm_settings(data, edits) if edits.any else logged_settings
    logged = logged_arm_trace(data)
    replayed = replay_arm(data, settings)
    tolerance = tolerance_for(data)
    agree = {
        "command": np.all(agree_within(replayed.command_rad, logged.command_rad, tolerance), 1),
        "activation": np.all(agree_within(replayed.activation, logged.activation, tolerance), 1),
        "arm_angle_activation": np.all(
            agree_within(replayed.arm_angle_activation, logged.arm_angle_activation, tolerance), 1
        ),
        "peak_activation": agree_within(
            replayed.peak_activation, logged.peak_activation, tolerance
        ),
        "selected_index": replayed.selected_index == logged.selected_index,
        "mode": np.asarray([a is b for a, b in zip(replayed.mode, logged.mode, strict=True)]),
    }
    exact = all(
        bool(np.all(np.all(agree_within(a, b, 0.0), axis=tuple(range(1, a.ndim)))))
        for a, b in (
            (replayed.command_rad, logged.command_rad),
            (replayed.activation, logged.activation),
            (replayed.arm_angle_activation, logged.arm_angle_activation),
            (replayed.peak_activation, logged.peak_activation),
        )
    ) and bool(np.all(agree["mode"]) and np.all(agree["selected_index"]))
    all_agree = np.ones(data.ticks, dtype=bool)
    for ok in agree.values():
        all_agree &= ok
    differs = np.flatnonzero(~all_agree)
    joint_diff = np.max(np.abs(replayed.command_rad - logged.command_rad), axis=1)
    cosine = np.clip(np.sum(replayed.direction * logged.direction, axis=1), -1.0, 1.0)
    first: dict[str, Any] | None = None
    if differs.size:
        i = int(differs[0])
        first = {
            "tick": int(data.tick[i]),
            "time_s": float(data.time_s[i]),
            "fields": [name for name, ok in agree.items() if not ok[i]],
            "logged": {"mode": logged.mode[i].value, "command_rad": logged.command_rad[i].tolist()},
            "replayed": {
                "mode": replayed.mode[i].value,
                "command_rad": replayed.command_rad[i].tolist(),
            },
        }
    index = np.arange(data.ticks)
    _write_csv(data, logged, replayed, out_dir / "difference.csv")
    return {
        **log_section(data, "arm", index, logged_settings.origin, edits),
        "exact": exact,
        "tolerance": tolerance,
        "agrees": bool(differs.size == 0),
        "ticks_differing": int(differs.size),
        "first_divergence": first,
        "difference": {
            "joint_command_rad": abs_stats(joint_diff),
            "direction_rad": abs_stats(np.arccos(cosine)),
        },
        "modes": {
            "logged": dict(Counter(m.value for m in logged.mode)),
            "replayed": dict(Counter(m.value for m in replayed.mode)),
            "ticks_differing": int(np.count_nonzero(~agree["mode"])),
            "changes_logged": mode_changes(logged.mode, data.tick)[:50],
            "changes_replayed": mode_changes(replayed.mode, data.tick)[:50],
        },
        "files": ["difference.csv"],
    }


def _write_csv(data: ArmLogData, logged: ArmTrace, replayed: ArmTrace, path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        joints = [f"j{k + 1}" for k in range(7)]
        writer.writerow(
            [
                "tick",
                "time_s",
                *(f"logged_{j}_rad" for j in joints),
                *(f"replayed_{j}_rad" for j in joints),
                "logged_mode",
                "replayed_mode",
            ]
        )
        for i in range(data.ticks):
            writer.writerow(
                [
                    int(data.tick[i]),
                    repr(float(data.time_s[i])),
                    *(repr(float(v)) for v in logged.command_rad[i]),
                    *(repr(float(v)) for v in replayed.command_rad[i]),
                    logged.mode[i].value,
                    replayed.mode[i].value,
                ]
            )
