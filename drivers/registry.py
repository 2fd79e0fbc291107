"""Drivers and range sources registered by name, imported lazily (python-can's ``BACKENDS``
pattern).

Built-in ones are listed below as ``(module, class)``; third parties add theirs through the
entry-point groups ``nfdrive.drivers`` and ``nfdrive.range_sources`` (value
``"package.module:ClassName"``) without touching nfdrive. One that cannot be imported raises
one :class:`DriverInitializationError`.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from nfdrive.drivers.base import Driver
from nfdrive.drivers.ranges import RangeSource
from nfdrive.errors import DriverInitializationError

ENTRY_POINT_GROUP = "nfdrive.drivers"
RANGE_SOURCE_GROUP = "nfdrive.range_sources"

#: Built-in drivers: name -> (module, class).
BUILTIN_DRIVERS: dict[str, tuple[str, str]] = {
    "sim": ("nfdrive.sim.driver", "SimPlanarDriver"),
    "sim_arm": ("nfdrive.sim.arm", "SimArmDriver"),
    "mavlink": ("nfdrive.drivers.mavlink", "MavlinkDriver"),
    "can_base": ("nfdrive.drivers.can", "CanBaseDriver"),
    "can_arm": ("nfdrive.drivers.can", "CanArmDriver"),
}


#: Built-in range sources (a range sensor beside a base driver): name -> (module, class).
BUILTIN_RANGE_SOURCES: dict[str, tuple[str, str]] = {
    "sim_lidar": ("nfdrive.sim.lidar", "SimLidar"),
    "can_ring": ("nfdrive.drivers.can.ring_source", "CanRingSource"),
}


def available_drivers() -> list[str]:
    """Names of every driver that can be loaded: built-in and registered by entry point."""
    return _available(BUILTIN_DRIVERS, ENTRY_POINT_GROUP)


def available_range_sources() -> list[str]:
    """Names of every range source: built-in and registered by entry point."""
    return _available(BUILTIN_RANGE_SOURCES, RANGE_SOURCE_GROUP)


def load_driver(name: str) -> type[Driver[Any, Any]]:
    """Import and return the driver class registered as ``name``."""
    cls: type[Driver[Any, Any]] = _load(name, "driver", BUILTIN_DRIVERS, ENTRY_POINT_GROUP, Driver)
    return cls


def load_range_source(name: str) -> type[RangeSource]:
    """Import and return the range-source class registered as ``name``."""
    cls: type[RangeSource] = _load(
        name, "range source", BUILTIN_RANGE_SOURCES, RANGE_SOURCE_GROUP, RangeSource
    )
    return cls


def _available(builtins: dict[str, tuple[str, str]], group: str) -> list[str]:
    names = set(builtins)
    names.update(ep.name for ep in entry_points(group=group))
    return sorted(names)


def _load(
    name: str, what: str, builtins: dict[str, tuple[str, str]], group: str, base: type
) -> Any:
    if name in builtins:
        module_name, class_name = builtins[name]
        try:
            module = importlib.import_module(module_name)
            cls = getattr(module, class_name)
        except (ImportError, AttributeError) as exc:
            raise DriverInitializationError(
                f"{what} {name!r}: cannot import {module_name}.{class_name}: {exc}"
            ) from None
    else:
        matches = [ep for ep in entry_points(group=group) if ep.name == name]
        if not matches:
            raise DriverInitializationError(
                f"unknown {what} {name!r}; available: {', '.join(_available(builtins, group))}"
            )
        try:
            cls = matches[0].load()
        except (ImportError, AttributeError) as exc:
            raise DriverInitializationError(
                f"{what} {name!r}: cannot load entry point {matches[0].value}: {exc}"
            ) from None
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise DriverInitializationError(
            f"{what} {name!r}: {cls!r} is not a {base.__name__} subclass"
        )
    return cls
