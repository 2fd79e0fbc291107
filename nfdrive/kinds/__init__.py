"""The robot kinds: what plugs into the one service for a mobile base and for an arm.

A kind (:class:`~nfdrive.runtime.kind.RobotKind`) lives in a module here
(:mod:`nfdrive.kinds.planar`, :mod:`nfdrive.kinds.arm`), with its records, schemas and log in
``nfdrive.io.<kind>`` and its figures in ``nfdrive.analysis.<kind>``. A config's kind follows
from its driver's class: the kind whose ``driver_base`` it derives from.

The kinds are imported when first asked for (they import the runtime, which asks for them).
"""

from __future__ import annotations

import contextlib
from typing import Any

from nfdrive.drivers.base import Driver
from nfdrive.drivers.ranges import RangeComposedDriver
from nfdrive.drivers.registry import load_driver, load_range_source
from nfdrive.errors import ConfigError, DriverError
from nfdrive.runtime.config import Config
from nfdrive.runtime.kind import AnyKind

#: A robot kind's class.
Kind = type[AnyKind]

__all__ = [
    "Kind",
    "create_driver",
    "kind_for_config",
    "kind_for_driver",
    "kinds",
    "planned_goal",
    "restart_driver",
]


def kinds() -> tuple[Kind, ...]:
    """Every robot kind, a :class:`~nfdrive.runtime.kind.RobotKind` subclass each."""
    from nfdrive.kinds.arm import ArmKind
    from nfdrive.kinds.planar import PlanarKind

    return (PlanarKind, ArmKind)


def kind_for_driver(driver_cls: type[Driver[Any, Any]]) -> Kind:
    """The kind a driver class is of (the kind whose driver base it derives from)."""
    for kind in kinds():
        if issubclass(driver_cls, kind.driver_base):
            return kind
    bases = ", ".join(kind.driver_base.__name__ for kind in kinds())
    raise ConfigError(
        f"driver {driver_cls.name!r}: {driver_cls.__name__} derives from none of the robot "
        f"kinds' driver bases ({bases})"
    )


def kind_for_config(config: Any) -> Kind:
    """The kind whose config ``config`` is."""
    for kind in kinds():
        if isinstance(config, kind.config_type):
            return kind
    raise TypeError(f"{type(config).__name__} is no robot kind's config")


def planned_goal(config: Config) -> Any:
    """The goal a run of ``config`` starts with, read without touching the device: ``[goal]``,
    else the one the driver's options bring (a simulated world's); None: it starts idle."""
    goal = getattr(config, "goal", None)  # every kind's config has one
    return (
        goal if goal is not None else load_driver(config.driver).options_goal(config.driver_options)
    )


def create_driver(config: Config) -> Driver[Any, Any]:
    """The configured driver (not yet configured), built by its class's ``create``, joined with
    its range source when ``[driver] ranges`` names one."""
    cls = load_driver(config.driver)
    context = config.driver_context()
    kind = kind_for_config(config)

    def make() -> Any:  # the kind's driver base
        driver = cls.create(config.driver_options, context)
        if not isinstance(driver, kind.driver_base):
            raise ConfigError(f"{config.source}: driver.name: {config.driver!r} is no {kind.name}")
        return driver

    if config.range_source is None:
        made: Driver[Any, Any] = make()
        return made
    name, options = config.range_source
    robot = config.driven_robot
    assert robot is not None, "a range source joins a mobile base only"
    return RangeComposedDriver(make(), load_range_source(name)(options, robot), make)


def restart_driver(driver: Driver[Any, Any], config: Config) -> Driver[Any, Any]:
    """A faulted driver brought back and active: its own ``reset()`` (the device's start-up
    again) where it has one, else a fresh instance of the same class, configured and activated
    (the old one closed first). DriverError when that fails."""
    if driver.can_reset:
        driver.reset()
    else:
        with contextlib.suppress(DriverError):
            driver.close()
        driver = type(driver).create(config.driver_options, config.driver_context())
        driver.configure()
    driver.activate()
    return driver
