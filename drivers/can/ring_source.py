"""The CAN range ring as a range source (``can_ring``): the ring on a bus of its own, beside a
base driver that is not on CAN (a MAVLink rover with the ring on the companion's CAN port).

An adapter over the ring's own code (:class:`~nfdrive.drivers.can.ring.RangeRingDecoder`, the
frame gate of :mod:`nfdrive.drivers.can.bus`): the same DBC, the same decoding and checks as the
``can_base`` driver's ring, without the CiA 402 master::

    [driver]
    name = "mavlink"
    ranges = "can_ring"
    [driver.can_ring]
    interface = "socketcan"
    channel = "can0"
    [driver.can_ring.ring]
    fov_deg = 360.0
    range_max_m = 50.0
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can
import canopen

from nfdrive.drivers.base import DriverContext
from nfdrive.drivers.can.bus import FrameGate, open_bus
from nfdrive.drivers.can.diffdrive import RingConfig
from nfdrive.drivers.can.ring import RangeRingDecoder, load_ring_layout, ring_angles
from nfdrive.drivers.ranges import RangeSource
from nfdrive.errors import DriverInitializationError, DriverOperationError
from nfdrive.interfaces import Pose2D, RangeScan, RobotSpec, require


@dataclass(frozen=True, slots=True)
class CanRingSourceConfig:
    """Options of ``[driver.can_ring]``: the bus and the ring."""

    #: python-can interface, channel and bitrate ("virtual" ignores the bitrate).
    interface: str = "virtual"
    channel: str = "nfdrive-ring"
    bitrate: int = 500_000
    ring: RingConfig = field(default_factory=RingConfig)
    #: How long ``open`` waits for the first complete sweep.
    first_data_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        require(self.bitrate > 0, "bitrate", "a positive integer", self.bitrate)
        require(
            0.0 < self.first_data_timeout_s < math.inf,
            "first_data_timeout_s",
            "a positive number",
            self.first_data_timeout_s,
        )


class CanRingSource(RangeSource):
    """The DBC-described range ring on its own CAN bus."""

    name = "can_ring"
    Config: ClassVar[type[Any] | None] = CanRingSourceConfig

    def __init__(self, config: CanRingSourceConfig, robot: RobotSpec) -> None:
        super().__init__(config, robot)
        ring = config.ring
        self._status_name = ring.status_message or None
        layout = load_ring_layout(ring.dbc_path, ring.message, self._status_name)
        self._angles = ring_angles(layout.count, math.radians(ring.fov_deg))
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._gate: FrameGate | None = None
        self._decoder: RangeRingDecoder | None = None
        self._lock = threading.Lock()
        self._fault: BaseException | None = None

    @classmethod
    def check_config(cls, options: Any, context: DriverContext) -> None:
        """Load the DBC, so that a missing or broken one is refused before anything starts."""
        ring = options.ring
        load_ring_layout(ring.dbc_path, ring.message, ring.status_message or None)

    def _on_fault(self, exc: BaseException) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = exc

    def open(self) -> None:
        """Open the bus, admit the ring's frames, wait for the first sweep."""
        config = self.config
        ring = config.ring
        decoder = RangeRingDecoder(
            ring.dbc_path, ring.message, self._status_name, ring.range_max_m, self._on_fault
        )
        # The gate hands the ring's frames to the decoder; nothing reaches this network.
        gate = FrameGate(canopen.Network(), self._on_fault)
        layout = decoder.layout
        gate.expect(layout.frame_id, layout.length, decoder.on_frame)
        if layout.status_id is not None:
            gate.expect(layout.status_id, layout.status_length, decoder.on_status)
        self._bus = open_bus(config.interface, config.channel, config.bitrate)
        self._decoder, self._gate = decoder, gate
        self._notifier = can.Notifier(self._bus, [gate], timeout=0.05)
        deadline = time.monotonic() + config.first_data_timeout_s
        while decoder.latest() is None:
            if time.monotonic() > deadline:
                raise DriverInitializationError(
                    f"range ring: no complete sweep of {ring.message} frames "
                    f"(0x{layout.frame_id:03X}) on {config.interface}:{config.channel} "
                    f"within {config.first_data_timeout_s} s"
                )
            threading.Event().wait(0.002)

    def read(self, now_ns: int, pose: Pose2D) -> RangeScan:
        """The newest complete sweep, stamped when its last frame arrived."""
        del pose  # a real sensor
        with self._lock:
            fault = self._fault
        if fault is not None:
            raise DriverOperationError(f"range ring: {fault}") from fault
        assert self._decoder is not None, "read before open"
        sweep = self._decoder.latest()
        if sweep is None:
            raise DriverOperationError("range ring: no complete sweep yet")
        ring = self.config.ring
        return RangeScan(
            stamp_ns=now_ns - (time.monotonic_ns() - sweep.stamp_ns),
            angles_rad=self._angles,
            ranges_m=sweep.ranges_m,
            range_max_m=ring.range_max_m,
            range_min_m=ring.range_min_m,
        )

    def close(self) -> None:
        """Stop the notifier and shut the bus; idempotent."""
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop()
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def diagnostics(self) -> dict[str, int | float | str]:
        """Frames seen and dropped, sweeps decoded."""
        gate, decoder = self._gate, self._decoder
        if gate is None or decoder is None:
            return {}
        counters = gate.counters()
        return {
            "frames": counters.frames,
            "unknown_id": counters.unknown_id,
            "wrong_length": counters.wrong_length,
            "error_frames": counters.error_frames,
            "sweeps": decoder.sweeps,
            "incomplete_sweeps": decoder.incomplete,
        }
