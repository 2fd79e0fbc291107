"""MAVLink 2 driver (``mavlink``): nfdrive as the onboard controller of an autopilot rover.

Importing this package imports pymavlink with MAVLink 2 and the ``ardupilotmega`` dialect,
settings that are process-wide (see :mod:`nfdrive.drivers.mavlink._pymavlink`).
"""

from __future__ import annotations

from nfdrive.drivers.mavlink.driver import (
    AutopilotKind,
    MavlinkConfig,
    MavlinkDriver,
    MavlinkStats,
    RangeMessages,
)

__all__ = [
    "AutopilotKind",
    "MavlinkConfig",
    "MavlinkDriver",
    "MavlinkStats",
    "RangeMessages",
]
