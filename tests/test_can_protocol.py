"""Byte-level checks of what the CAN driver puts on the bus, against a scripted SDO server and
against the emulated drive, plus the DBC range ring and the units."""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from nfdrive.drivers.can.bus import FrameGate, GatedNetwork
from nfdrive.drivers.can.cia402 import Cia402Drive, DriveMode, DriveUnits, SyncClock
from nfdrive.drivers.can.diffdrive import integrate_wheels
from nfdrive.drivers.can.ring import RangeRingDecoder
from nfdrive.errors import ConfigError
from nfdrive.interfaces import Pose2D, VelocityCommand
from nfdrive.resources import config_file
from nfdrive.runtime.config import load_config

from .can_helpers import (  # noqa: F401 - fixtures
    BUSES,
    CAN_BASE_CONFIG,
    Sniffer,
    base_config,
    fresh_channel,
    no_leaked_buses,
    rig,
    wait_until,
)

EDS = config_file("cia402_drive.eds")


class ScriptedSdoServer:
    """Answers every expedited SDO download of one node and records it as raw frames."""

    def __init__(self, channel: str, node_id: int) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.node_id = node_id
        self.requests: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.01)
            if msg is None or msg.arbitration_id != 0x600 + self.node_id:
                continue
            data = bytes(msg.data)
            self.requests.append(data)
            reply = bytes([0x60]) + data[1:4] + bytes(4)
            self.bus.send(
                can.Message(arbitration_id=0x580 + self.node_id, data=reply, is_extended_id=False)
            )

    def writes(self) -> list[tuple[int, int, int]]:
        """``(index, subindex, value)`` of every download, in order."""
        out = []
        for frame in self.requests:
            size = 4 - ((frame[0] >> 2) & 0x3)
            value = int.from_bytes(frame[4 : 4 + size], "little")
            out.append((frame[1] | frame[2] << 8, frame[3], value))
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()


@contextmanager
def master_and_script(
    node_id: int, mode: DriveMode
) -> Iterator[tuple[Cia402Drive, ScriptedSdoServer]]:
    channel = fresh_channel("virtual")
    server = ScriptedSdoServer(channel, node_id)
    bus = can.Bus(interface="virtual", channel=channel)
    network = GatedNetwork(bus, 0.01)
    gate = FrameGate(network, lambda exc: None)
    drive = Cia402Drive(network, node_id, "test", canopen.import_od(str(EDS)), mode, SyncClock())
    for can_id, length in drive.expected_frames().items():
        gate.expect(can_id, length)
    notifier = can.Notifier(bus, [gate], timeout=0.05)
    try:
        yield drive, server
    finally:
        notifier.stop()
        bus.shutdown()
        server.close()


@pytest.mark.parametrize(
    ("mode", "target_entry"),
    [
        (DriveMode.CYCLIC_SYNCHRONOUS_VELOCITY, 0x60FF0020),
        (DriveMode.CYCLIC_SYNCHRONOUS_POSITION, 0x607A0020),
    ],
)
def test_pdo_mapping_written_by_the_driver_byte_by_byte(mode: DriveMode, target_entry: int) -> None:
    with master_and_script(5, mode) as (drive, server):
        drive.configure_pdos(rpdo_deadline_ms=200)
        writes = server.writes()
        frames = list(server.requests)
    assert writes == [
        # unused PDOs off first
        (0x1401, 1, 0x80000305),
        (0x1402, 1, 0x80000405),
        (0x1403, 1, 0x80000505),
        (0x1802, 1, 0x80000385),
        (0x1803, 1, 0x80000485),
        # RPDO1: disable, synchronous, deadline, unmap, map, count, enable
        (0x1400, 1, 0x80000205),
        (0x1400, 2, 1),
        (0x1400, 5, 200),
        (0x1600, 0, 0),
        (0x1600, 1, 0x60400010),
        (0x1600, 2, target_entry),
        (0x1600, 0, 2),
        (0x1400, 1, 0x00000205),
        # TPDO1: statusword and position actual value
        (0x1800, 1, 0x80000185),
        (0x1800, 2, 1),
        (0x1A00, 0, 0),
        (0x1A00, 1, 0x60410010),
        (0x1A00, 2, 0x60640020),
        (0x1A00, 0, 2),
        (0x1800, 1, 0x00000185),
        # TPDO2: velocity actual value
        (0x1801, 1, 0x80000285),
        (0x1801, 2, 1),
        (0x1A01, 0, 0),
        (0x1A01, 1, 0x606C0020),
        (0x1A01, 0, 1),
        (0x1801, 1, 0x00000285),
    ]
    # Expedited downloads with the size indicated: 4 bytes (0x23), 2 (0x2B), 1 (0x2F).
    assert frames[9] == bytes([0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60])
    assert frames[7] == bytes([0x2B, 0x00, 0x14, 0x05, 0xC8, 0x00, 0x00, 0x00])
    assert frames[6] == bytes([0x2F, 0x00, 0x14, 0x02, 0x01, 0x00, 0x00, 0x00])


@pytest.mark.parametrize("interface", BUSES)
def test_cyclic_frames_and_the_emulated_drive_applying_them(interface: str) -> None:
    config = base_config()
    with rig(config, interface) as r:
        with Sniffer(interface, r.options.channel) as sniffer:
            r.driver.configure()
            r.driver.activate()
            # What the emulated drive holds now is what the driver wrote, re-read over PDO.
            rpdo = r.base.left.node.rpdo[1]
            assert [(v.index, v.length) for v in rpdo.map] == [(0x6040, 16), (0x60FF, 32)]
            assert rpdo.cob_id == 0x201
            assert rpdo.trans_type == 1
            tpdo1 = r.base.right.node.tpdo[1]
            assert [(v.index, v.length) for v in tpdo1.map] == [(0x6041, 16), (0x6064, 32)]
            r.driver.read(time.monotonic_ns())
            r.driver.write(VelocityCommand(1.0, 0.0))
            # 1 m/s on a 0.5 m wheel is 2 rad/s: 2 * 4096 * 10 / 2pi increments/s, mirrored
            # left. That tick's frames, from the first RPDO with this speed on.
            counts = round(2.0 * 4096 * 10 / (2 * math.pi))
            tick = struct.pack("<Hi", 0x000F, -counts)
            frames = sniffer.wait_for(
                lambda i: i in (0x201, 0x202, 0x080),
                3,
                1.0,
                starting=lambda m: m.arbitration_id == 0x201 and bytes(m.data) == tick,
            )
        assert [f.arbitration_id for f in frames] == [0x201, 0x202, 0x080]
        assert bytes(frames[0].data) == struct.pack("<Hi", 0x000F, -counts)
        assert bytes(frames[1].data) == struct.pack("<Hi", 0x000F, counts)
        assert len(frames[2].data) == 0
        wait_until("the target applied", lambda: r.base.right.target_velocity == counts)
        assert r.base.left.target_velocity == -counts


def test_ring_frames_decode_to_ranges_through_the_dbc() -> None:
    dbc = config_file("range_ring.dbc")
    decoder = RangeRingDecoder(dbc, "RangeRing", "RingStatus", 50.0, lambda exc: None)
    assert decoder.layout.count == 48
    assert len(decoder.layout.banks) == 12
    ranges = [math.inf] * 48
    ranges[0], ranges[24], ranges[47] = 1.25, 49.99, 0.0
    from nfdrive.sim.emulators.can_devices import EmulatedRangeRing

    class Sink:
        def send_message(self, can_id: int, data: bytes) -> None:
            decoder.on_frame(can.Message(arbitration_id=can_id, data=data))

    sensor = None
    ring = EmulatedRangeRing(Sink(), dbc, "RangeRing", "RingStatus", sensor, 20.0)  # type: ignore[arg-type]
    for can_id, data in ring.frames(ranges):
        assert can_id == 0x310
        assert len(data) == 8
        decoder.on_frame(can.Message(arbitration_id=can_id, data=data))
    sweep = decoder.latest()
    assert sweep is not None
    expected = np.array(ranges)
    assert np.allclose(sweep.ranges_m[np.isfinite(expected)], expected[np.isfinite(expected)])
    assert np.all(np.isinf(sweep.ranges_m[~np.isfinite(expected)]))


def test_units_and_odometry() -> None:
    units = DriveUnits(counts_per_rev=4096, gear_ratio=10.0, direction=-1)
    assert units.velocity_counts(2 * math.pi) == -40960
    assert units.position_rad(-40960) == pytest.approx(2 * math.pi)
    assert units.velocity_counts(1e12) == -(2**31)  # saturated (mirrored), never wrapped
    # A quarter turn on the spot with a track of 2 m: each wheel rolls pi/2 m.
    pose = integrate_wheels(Pose2D(0.0, 0.0, 0.0), -math.pi / 2, math.pi / 2, 2.0)
    assert pose.yaw_rad == pytest.approx(math.pi / 2)
    assert math.hypot(pose.x_m, pose.y_m) == pytest.approx(0.0, abs=1e-12)
    from nfdrive.drivers.can.cia402 import wrap_delta_int32

    assert wrap_delta_int32(-(2**31) + 5, 2**31 - 5) == 10


def test_config_errors_name_the_key(tmp_path: Path) -> None:
    assert load_config(CAN_BASE_CONFIG).driver == "can_base"
    bad = tmp_path / "bad_can_base.toml"
    bad.write_text(CAN_BASE_CONFIG.read_text().replace("direction = -1", "direction = 2"))
    with pytest.raises(ConfigError, match=r"driver\.can_base\.left\.direction: expected 1 or -1"):
        load_config(bad)
