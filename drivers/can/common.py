"""The options every CAN driver of CiA 402 drives has: the link (the bus, the timing and the
fail-safe guards, :class:`CanLinkOptions`, the base of each driver's ``Config``), a drive's
node id and units (:class:`DriveConfig`), and the drives' object dictionary (:func:`load_eds`).
The driver base that owns the master is :class:`~nfdrive.drivers.can.driver.CanopenDriver`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen

from nfdrive.drivers.can.cia402 import DriveUnits, StartupSettings
from nfdrive.errors import ConfigError
from nfdrive.interfaces import require
from nfdrive.resources import config_file

__all__ = ["CanLinkOptions", "DriveConfig", "load_eds"]


def load_eds(path: Path, error: type[Exception] = ConfigError) -> Any:
    """The drives' object dictionary, or one error naming the file."""
    try:
        return canopen.import_od(str(path))
    except (OSError, ValueError, KeyError) as exc:
        raise error(f"{path}: cannot load the EDS: {exc}") from None


@dataclass(frozen=True, slots=True)
class DriveConfig:
    """One drive of a config: its node id and its units."""

    node_id: int
    counts_per_rev: int = 4096
    gear_ratio: float = 1.0
    direction: int = 1
    offset_counts: int = 0

    def __post_init__(self) -> None:
        require(1 <= self.node_id <= 127, "node_id", "a node id in 1..127", self.node_id)
        self.units()  # validates the rest

    def units(self) -> DriveUnits:
        """Counts to radians at the output."""
        return DriveUnits(self.counts_per_rev, self.gear_ratio, self.direction, self.offset_counts)


@dataclass(frozen=True, slots=True)
class CanLinkOptions:
    """The bus, timing and guard options every CAN driver's config has (its base class)."""

    #: python-can interface, channel and bitrate ("virtual" ignores the bitrate).
    interface: str = "virtual"
    channel: str = "nfdrive"
    bitrate: int = 500_000
    #: Object dictionary of the drives; None (left out): the shipped ``configs/cia402_drive.eds``.
    eds: Path | None = None
    #: Producer heartbeat time written to the drives, and how many may be missed (by the
    #: drives' heartbeats here, and by the master's at the drives).
    heartbeat_period_s: float = 0.1
    heartbeat_misses: int = 3
    #: The master's own heartbeat: its node id (none of the drives') and period. Each drive's
    #: consumer (0x1016) times out after ``heartbeat_misses`` of these periods and quick-stops.
    master_node_id: int = 127
    master_heartbeat_period_s: float = 0.1
    #: RPDO deadline written to the drives (those that act on it quick-stop without RPDOs this
    #: long); 0: off.
    rpdo_deadline_s: float = 0.2
    sdo_timeout_s: float = 0.3
    #: Longest wait for a state of the CiA 402 state machine at start-up.
    state_timeout_s: float = 1.0
    send_timeout_s: float = 0.01
    #: Longest wait, on activation, for the first TPDOs (and a first complete sweep).
    first_data_timeout_s: float = 1.0
    #: A drive at its internal limit (statusword bit 11) or not following its commands this
    #: long is a fault (a warning after a quarter of it).
    limit_fault_s: float = 0.5
    #: Longest wait on a stop for standstill after the ramp; then a quick stop, then disable.
    standstill_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_period_s",
            "master_heartbeat_period_s",
            "sdo_timeout_s",
            "state_timeout_s",
            "send_timeout_s",
            "first_data_timeout_s",
            "limit_fault_s",
            "standstill_timeout_s",
        ):
            value = getattr(self, name)
            require(0.0 < value < math.inf, name, "a positive number", value)
        require(
            self.heartbeat_misses >= 1,
            "heartbeat_misses",
            "an integer >= 1",
            self.heartbeat_misses,
        )
        require(
            self.heartbeat_period_s <= 65.535,
            "heartbeat_period_s",
            "at most 65.535 s (UNSIGNED16 ms)",
            self.heartbeat_period_s,
        )
        require(
            self.master_heartbeat_period_s * self.heartbeat_misses <= 65.535,
            "master_heartbeat_period_s",
            "at most 65.535 s (UNSIGNED16 ms) over heartbeat_misses",
            self.master_heartbeat_period_s,
        )
        require(
            1 <= self.master_node_id <= 127,
            "master_node_id",
            "a node id in 1..127",
            self.master_node_id,
        )
        require(
            0.0 <= self.rpdo_deadline_s <= 65.535,
            "rpdo_deadline_s",
            "a time in [0, 65.535] s",
            self.rpdo_deadline_s,
        )
        require(self.bitrate > 0, "bitrate", "a positive integer", self.bitrate)

    @property
    def eds_path(self) -> Path:
        """The EDS in use."""
        return self.eds if self.eds is not None else config_file("cia402_drive.eds")

    @property
    def consumer_timeout_ms(self) -> int:
        """The heartbeat consumer time written to the drives (0x1016), ms, rounded up."""
        return math.ceil(self.master_heartbeat_period_s * self.heartbeat_misses * 1000 - 1e-9)

    @property
    def startup(self) -> StartupSettings:
        """What start-up writes to each drive."""
        return StartupSettings(
            heartbeat_ms=round(self.heartbeat_period_s * 1000),
            rpdo_deadline_ms=round(self.rpdo_deadline_s * 1000),
            sdo_timeout_s=self.sdo_timeout_s,
            state_timeout_s=self.state_timeout_s,
            master_node_id=self.master_node_id,
            consumer_timeout_ms=self.consumer_timeout_ms,
        )

    def check_node_ids(self, field: str, node_ids: Sequence[int]) -> None:
        """The master's node id must be none of the drives' (``field`` names them)."""
        require(
            self.master_node_id not in node_ids,
            "master_node_id",
            f"a node id other than the drives' ({field}: {list(node_ids)})",
            self.master_node_id,
        )
