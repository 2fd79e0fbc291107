"""One contract for every registered driver (python-can's back-to-back suite over every
backend): built by the registry's one constructor, the lifecycle in its order, commands gated
by the kind's base, an idempotent close, a background thread's fault re-raised on the loop's
side, and recovery by ``reset``.

Each driver runs against its device: the simulated ones alone, the MAVLink driver against the
emulated autopilot (its own process), the CAN drivers against the emulated drives on python-can's
``virtual`` bus.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from nfdrive.drivers import DriverState, available_drivers, load_driver
from nfdrive.drivers.base import ArmDriver, Driver, DriverContext, PlanarDriver
from nfdrive.drivers.registry import BUILTIN_DRIVERS
from nfdrive.errors import DriverOperationError, DriverStateError
from nfdrive.interfaces import ArmObservation, JointCommand, PlanarObservation, VelocityCommand
from nfdrive.kinematics import forward_kinematics
from nfdrive.runtime.config import load_any_config, load_config
from nfdrive.sim.arena import load_arena

from .can_helpers import CAN_ARM_CONFIG, CAN_BASE_CONFIG, fresh_channel, no_leaked_buses  # noqa: F401
from .mavlink_helpers import PROXIMITY_CONFIG, autopilot, free_udp_port, rover_config

REPO = Path(__file__).resolve().parents[1]
PERIOD_NS = 10_000_000
#: No-hang bound on the loop of reads a contract check drives (the devices answer in ms).
PATIENCE_S = 10.0


@dataclass
class DriverRig:
    """How to build one registered driver for its device, and what to send it."""

    name: str
    options: Any
    context: DriverContext
    #: A command within the limits for an observation (the arm's hold, a slow drive).
    good: Callable[[Any], Any]
    #: A command that is not finite (a planar one; an arm's whose array a bug changed).
    bad: Callable[[], Any]
    #: A command that is valid whatever the robot does (to be refused by state alone).
    idle: Any

    def make(self) -> Driver[Any, Any]:
        """The driver, built as the service builds it."""
        return load_driver(self.name).create(self.options, self.context)


def _planar(name: str, options: Any, context: DriverContext) -> DriverRig:
    return DriverRig(
        name,
        options,
        context,
        good=lambda obs: VelocityCommand(0.1, 0.0),
        bad=lambda: VelocityCommand(math.nan, 0.0),
        idle=VelocityCommand.zero(),
    )


def _arm(name: str, options: Any, context: DriverContext) -> DriverRig:
    return DriverRig(
        name,
        options,
        context,
        good=lambda obs: JointCommand(obs.positions_rad.copy()),
        bad=_corrupted_joint_command,
        idle=JointCommand(np.zeros(7)),
    )


def _corrupted_joint_command() -> JointCommand:
    """Valid when built, then a NaN in its array (a command's arrays must not change; a bug may
    still do it): the gate is the last check before the drives."""
    command = JointCommand(np.zeros(7))
    command.positions_rad[3] = math.nan
    return command


@contextmanager
def _sim() -> Iterator[DriverRig]:
    config = load_any_config(REPO / "configs" / "indoor.toml")
    yield _planar("sim", config.driver_options, config.driver_context())


@contextmanager
def _sim_arm() -> Iterator[DriverRig]:
    config = load_any_config(REPO / "configs" / "arm_fig8.toml")
    yield _arm("sim_arm", config.driver_options, config.driver_context())


@contextmanager
def _mavlink() -> Iterator[DriverRig]:
    port = free_udp_port()
    config = rover_config(port, path=PROXIMITY_CONFIG)
    with autopilot(port):
        yield _planar("mavlink", config.driver_options, config.driver_context())


@contextmanager
def _can_base() -> Iterator[DriverRig]:
    from nfdrive.sim.emulators.can_devices import EmulatedBase

    config = load_config(CAN_BASE_CONFIG)
    options = dataclasses.replace(config.driver_options, channel=fresh_channel("virtual"))
    arena = load_arena(REPO / "configs" / "arenas" / "paper_fig2.toml")
    bus = can.Bus(interface="virtual", channel=options.channel)
    with EmulatedBase(options, arena, config.robot.radius_m, bus=bus):
        yield _planar("can_base", options, config.driver_context())


@contextmanager
def _can_arm() -> Iterator[DriverRig]:
    from nfdrive.sim.arm import FIGURE8
    from nfdrive.sim.emulators.can_arm import EmulatedArm

    config = load_any_config(CAN_ARM_CONFIG)
    options = dataclasses.replace(config.driver_options, channel=fresh_channel("virtual"))
    bus = can.Bus(interface="virtual", channel=options.channel)
    with EmulatedArm(options, FIGURE8.start_rad, bus=bus):
        yield _arm("can_arm", options, config.driver_context())


RIGS: dict[str, Callable[[], Any]] = {
    "sim": _sim,
    "sim_arm": _sim_arm,
    "mavlink": _mavlink,
    "can_base": _can_base,
    "can_arm": _can_arm,
}


def test_every_registered_driver_has_a_contract_rig() -> None:
    # A driver added to the registry without a rig here would escape the contract.
    assert set(BUILTIN_DRIVERS) == set(RIGS)
    assert set(RIGS) <= set(available_drivers())


@pytest.fixture(params=sorted(RIGS))
def rig(request: pytest.FixtureRequest) -> Iterator[DriverRig]:
    with RIGS[request.param]() as made:
        yield made


def state(driver: Driver[Any, Any]) -> DriverState:
    """The driver's state, read through a call so that mypy does not narrow it."""
    return driver.state


def _now() -> int:
    return time.monotonic_ns()


def _read(driver: Driver[Any, Any]) -> Any:
    """The newest observation; a driver whose device has not answered yet is given time."""
    deadline = time.monotonic() + PATIENCE_S
    while True:
        try:
            return driver.read(_now())
        except DriverOperationError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)


def test_the_registry_builds_the_driver_of_its_kind(rig: DriverRig) -> None:
    driver = rig.make()
    with driver:
        assert type(driver) is load_driver(rig.name)
        assert driver.name == rig.name
        assert isinstance(driver, PlanarDriver | ArmDriver)
        assert driver.state is DriverState.UNCONFIGURED
        if isinstance(driver, ArmDriver):
            assert driver.model.name == rig.options.model


def test_the_lifecycle_runs_in_its_order_and_close_is_idempotent(rig: DriverRig) -> None:
    driver = rig.make()
    with driver:
        with pytest.raises(DriverStateError):
            driver.read(_now())
        with pytest.raises(DriverStateError):
            driver.activate()
        with pytest.raises(DriverStateError, match="only while active"):
            driver.write(rig.idle)
        driver.configure()
        assert driver.state is DriverState.INACTIVE
        with pytest.raises(DriverStateError):
            driver.configure()
        with pytest.raises(DriverStateError, match="only while active"):
            driver.write(rig.idle)
        driver.activate()
        assert state(driver) is DriverState.ACTIVE
        observation = _read(driver)
        kind = PlanarObservation if isinstance(driver, PlanarDriver) else ArmObservation
        assert isinstance(observation, kind)
        driver.write(rig.good(observation))
        driver.deactivate()
        assert state(driver) is DriverState.INACTIVE
        with pytest.raises(DriverStateError, match="only while active"):
            driver.write(rig.idle)
        driver.close()
        assert state(driver) is DriverState.CLOSED
        driver.close()  # again: nothing happens
        assert state(driver) is DriverState.CLOSED
        with pytest.raises(DriverStateError):
            driver.read(_now())


def test_the_gate_refuses_a_non_finite_command_and_nothing_else_moves(rig: DriverRig) -> None:
    driver = rig.make()
    with driver:
        driver.configure()
        driver.activate()
        _read(driver)
        with pytest.raises(DriverOperationError, match=r"non-finite|bad joint targets"):
            driver.write(rig.bad())
        assert driver.state is DriverState.FAULT
        with pytest.raises(DriverOperationError):
            driver.read(_now())  # the fault stays until a reset


def test_the_gate_holds_commands_to_the_limits(rig: DriverRig) -> None:
    driver = rig.make()
    with driver:
        driver.configure()
        driver.activate()
        observation = _read(driver)
        if isinstance(driver, PlanarDriver):
            # Clamped to the robot's limits, sent: the driver carries on.
            too_fast = VelocityCommand(10.0 * driver.robot.max_linear_mps, -100.0)
            assert driver._gate(too_fast) == VelocityCommand(
                driver.robot.max_linear_mps, -driver.robot.max_angular_radps
            )
            driver.write(too_fast)
            assert driver.state is DriverState.ACTIVE
        else:
            assert isinstance(driver, ArmDriver)
            beyond = observation.positions_rad.copy()
            beyond[1] = driver.model.limits[1] + math.radians(0.5)
            with pytest.raises(DriverOperationError, match=r"beyond the joint limits refused: "):
                driver.write(JointCommand(beyond))
            assert driver.state is DriverState.FAULT


def test_a_fault_of_a_background_thread_is_raised_at_the_next_call(rig: DriverRig) -> None:
    driver = rig.make()
    with driver:
        driver.configure()
        driver.activate()
        _read(driver)
        thread = threading.Thread(
            target=lambda: driver._report_fault(DriverOperationError("device thread: broken"))
        )
        thread.start()
        thread.join()
        with pytest.raises(DriverOperationError, match="device thread: broken"):
            driver.read(_now())
        assert driver.state is DriverState.FAULT
        with pytest.raises(DriverOperationError, match="device thread: broken"):
            driver.write(rig.idle)


def test_reset_brings_a_faulted_driver_back_without_moving_it(rig: DriverRig) -> None:
    driver = rig.make()
    with driver:
        driver.configure()
        driver.activate()
        before = _read(driver)
        driver._report_fault(DriverOperationError("device thread: broken"))
        with pytest.raises(DriverOperationError):
            driver.read(_now())
        if not driver.can_reset:
            # The service replaces such a driver by a new instance (a restart).
            with pytest.raises(DriverStateError, match="cannot reset"):
                driver.reset()
            return
        driver.reset()
        assert driver.state is DriverState.INACTIVE
        assert driver.fault is None
        driver.activate()
        after = _read(driver)
        driver.write(rig.good(after))
        if isinstance(driver, ArmDriver):
            # Enabled holding where the joints stood: the flange has not moved.
            flange = forward_kinematics(driver.model, after.positions_rad).position_m
            start = forward_kinematics(driver.model, before.positions_rad).position_m
            assert float(np.linalg.norm(flange - start)) < 1e-3
        else:
            moved_m = math.hypot(after.pose.x_m - before.pose.x_m, after.pose.y_m - before.pose.y_m)
            assert moved_m < 0.5


@pytest.mark.parametrize(
    ("config", "change", "key"),
    [
        # One RPDO per tick: a deadline a drive acts on must outlast the loop period.
        (CAN_BASE_CONFIG, ("rpdo_deadline_s = 0.2", "rpdo_deadline_s = 0.005"), "rpdo_deadline_s"),
        (CAN_ARM_CONFIG, ("rate_hz = 100.0", "rate_hz = 5.0"), "rpdo_deadline_s"),
        # One set-point per tick: PX4 leaves OFFBOARD below 2 Hz (COM_OF_LOSS_T).
        (PROXIMITY_CONFIG, ("rate_hz = 50.0", "rate_hz = 1.5"), "px4_offboard_loss_s"),
    ],
)
def test_a_driver_refuses_deadlines_the_loop_cannot_meet(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    config: Path,
    change: tuple[str, str],
    key: str,
) -> None:
    from nfdrive.cli import main

    text = config.read_text()
    assert change[0] in text
    bad = tmp_path / config.name
    bad.write_text(text.replace(change[0], change[1], 1))
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: driver." in err
    assert f".{key}: expected" in err
    assert "loop" in err
    assert main(["check", str(config)]) == 0
    capsys.readouterr()
