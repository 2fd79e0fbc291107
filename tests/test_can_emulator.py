"""The emulated CiA 402 drive (``nfdrive.sim.emulators.can_devices``) acts on the master-loss, stop
and limit objects as a standard drive does, seen through the protocol alone: a bare canopen master
(SDO, NMT, its own heartbeat), no nfdrive driver. Each rule's source is named where the
emulator implements it. On python-can's ``virtual`` bus and, with
``NFDRIVE_TEST_CAN_CHANNEL=vcan0``, on SocketCAN (time dilated in an emulated machine).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import canopen
import pytest

from nfdrive.resources import config_file
from nfdrive.sim.emulators.can_devices import EMCY_HEARTBEAT, SW_INTERNAL_LIMIT, EmulatedDrive

from .can_helpers import (  # noqa: F401 - fixtures
    BUSES,
    TIME_SCALE,
    Rig,
    base_config,
    no_leaked_buses,
    rig,
    time_scale,
    wait_until,
)

pytestmark = [pytest.mark.timeout(60 * TIME_SCALE), pytest.mark.parametrize("interface", BUSES)]

EDS = config_file("cia402_drive.eds")
MASTER = 127
#: A wheel speed to run at, increments/s (0.5 m/s on the shipped base's wheel), and a ramp.
SPEED = 6500
DECEL = 20_000


@contextmanager
def bare_master(r: Rig) -> Iterator[tuple[canopen.Network, Any]]:
    """A canopen network on the rig's channel and the left drive (node 1) as a RemoteNode."""
    network = canopen.Network()
    network.connect(interface=r.options.interface, channel=r.options.channel)
    node: Any = canopen.RemoteNode(1, str(EDS))
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 1.0 * time_scale(r.options.interface)
    try:
        yield network, node
    finally:
        network.disconnect()


def run_at(node: Any, drive: EmulatedDrive, speed: int) -> None:
    """Cyclic synchronous velocity, OPERATION ENABLED, at ``speed`` (all over SDO)."""
    node.sdo[0x6060].raw = 9
    for controlword in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = controlword
    assert drive.state == "OPERATION ENABLED"
    node.sdo[0x60FF].raw = speed
    wait_until("the drive at speed", lambda: drive.velocity_counts == speed)


def test_a_drive_whose_masters_heartbeat_stops_quick_stops(interface: str) -> None:
    scale = time_scale(interface)
    period_s = 0.1 * scale  # the shipped master heartbeat
    timeout_ms = round(3 * period_s * 1000)
    with rig(base_config(), interface) as r, bare_master(r) as (network, node):
        drive = r.base.left
        emcy: list[int] = []
        node.emcy.add_callback(lambda error: emcy.append(error.code))
        node.sdo[0x6085].raw = DECEL
        node.sdo[0x1016][1].raw = (MASTER << 16) | timeout_ms
        run_at(node, drive, SPEED)
        # CANopenNode's consumer watches only from the producer's first heartbeat on.
        threading.Event().wait(2 * timeout_ms / 1000)
        assert drive.state == "OPERATION ENABLED"
        heartbeat = network.send_periodic(0x700 + MASTER, bytes([0x05]), period_s)
        try:
            threading.Event().wait(2 * timeout_ms / 1000)
            assert drive.state == "OPERATION ENABLED"  # beating: nothing happens
        finally:
            heartbeat.stop()  # type: ignore[no-untyped-call]
        # The master is gone: 0x6007 = 1 (the EDS default) is a fault, braked on the quick
        # stop ramp; EMCY 0x8130; 0x1029:01 = 0 takes the node to PRE-OPERATIONAL.
        wait_until("the drive faulted and standing", lambda: drive.state == "FAULT")
        assert drive.velocity_counts == 0.0
        assert drive.power_off[-1] == ("FAULT", 0.0)  # braked first
        wait_until("the EMCY", lambda: EMCY_HEARTBEAT in emcy)
        assert drive.node.nmt.state == "PRE-OPERATIONAL"
        # With 0x6007 = 3 the reaction is a quick stop: QUICK STOP ACTIVE, then (0x605A = 2)
        # SWITCH ON DISABLED once it stands.
        node.sdo[0x6040].raw = 0x00
        drive.clear_fault()
        node.sdo[0x6040].raw = 0x80
        node.sdo[0x6007].raw = 3
        node.nmt.state = "OPERATIONAL"
        heartbeat = network.send_periodic(0x700 + MASTER, bytes([0x05]), period_s)
        try:
            run_at(node, drive, SPEED)
        finally:
            heartbeat.stop()  # type: ignore[no-untyped-call]
        wait_until("the drive out of OPERATION ENABLED", lambda: drive.state != "OPERATION ENABLED")
        wait_until("the drive disabled", lambda: drive.state == "SWITCH ON DISABLED")
        assert drive.power_off[-1] == ("SWITCH ON DISABLED", 0.0)


def test_two_consumer_entries_for_one_node_are_refused(interface: str) -> None:
    with rig(base_config(), interface) as r, bare_master(r) as (_, node):
        node.sdo[0x1016][1].raw = (MASTER << 16) | 300
        with pytest.raises(canopen.SdoAbortedError) as refused:
            node.sdo[0x1016][2].raw = (MASTER << 16) | 500
        assert refused.value.code == 0x06040043  # CANopenNode: ODR_PAR_INCOMPAT
        node.sdo[0x1016][2].raw = (5 << 16) | 500  # another node is fine


@pytest.mark.parametrize("option", [0, 1])
def test_a_shutdown_coasts_or_brakes_by_the_shutdown_option(option: int, interface: str) -> None:
    with rig(base_config(), interface) as r, bare_master(r) as (_, node):
        drive = r.base.left
        node.sdo[0x605B].raw = option
        node.sdo[0x6084].raw = DECEL
        run_at(node, drive, SPEED)
        node.sdo[0x6040].raw = 0x06  # shutdown
        if option == 0:
            # disable drive function: the power stage off at once, at speed; the load rolls on
            assert drive.state == "READY TO SWITCH ON"
            assert drive.power_off[-1] == ("READY TO SWITCH ON", float(SPEED))
            assert drive.velocity_counts > 0.5 * SPEED
        else:
            # slow down on the slow down ramp, then disable: off only at standstill
            assert drive.state == "OPERATION ENABLED"
            wait_until("the drive disabled", lambda: drive.state == "READY TO SWITCH ON")
            assert drive.power_off[-1] == ("READY TO SWITCH ON", 0.0)


def test_transition_16_exists_only_for_quick_stop_options_5_to_8(interface: str) -> None:
    with rig(base_config(), interface) as r, bare_master(r) as (_, node):
        drive = r.base.left
        node.sdo[0x6085].raw = DECEL
        node.sdo[0x605A].raw = 6  # quick stop ramp, stay in QUICK STOP ACTIVE
        run_at(node, drive, SPEED)
        node.sdo[0x6040].raw = 0x02  # quick stop
        assert drive.state == "QUICK STOP ACTIVE"
        wait_until("standstill", lambda: drive.velocity_counts == 0.0)
        assert drive.state == "QUICK STOP ACTIVE"  # stays, holding
        node.sdo[0x6040].raw = 0x0F  # enable operation: transition 16
        assert drive.state == "OPERATION ENABLED"
        node.sdo[0x605A].raw = 2  # quick stop ramp, then SWITCH ON DISABLED
        node.sdo[0x60FF].raw = SPEED
        wait_until("the drive at speed", lambda: drive.velocity_counts == SPEED)
        node.sdo[0x6040].raw = 0x02
        node.sdo[0x6040].raw = 0x0F  # no transition 16 for option 2: ignored
        assert drive.state == "QUICK STOP ACTIVE"
        wait_until("the drive disabled", lambda: drive.state == "SWITCH ON DISABLED")
        assert drive.power_off[-1] == ("SWITCH ON DISABLED", 0.0)


def test_a_target_beyond_the_speed_limits_is_limited_and_bit_11_set(interface: str) -> None:
    with rig(base_config(), interface) as r, bare_master(r) as (_, node):
        drive = r.base.left
        node.sdo[0x607F].raw = SPEED
        run_at(node, drive, SPEED)
        assert not node.sdo[0x6041].raw & SW_INTERNAL_LIMIT
        node.sdo[0x60FF].raw = 3 * SPEED
        threading.Event().wait(0.05 * time_scale(interface))
        assert drive.velocity_counts == SPEED
        assert node.sdo[0x6041].raw & SW_INTERNAL_LIMIT
        # 0x6080, max motor speed in rpm, through 0x608F (4096 increments per revolution)
        node.sdo[0x607F].raw = 10 * SPEED
        node.sdo[0x6080].raw = 60
        wait_until("the motor speed limit", lambda: drive.velocity_counts == 4096)
        assert node.sdo[0x6041].raw & SW_INTERNAL_LIMIT
        node.sdo[0x60FF].raw = 2000
        wait_until("the new target", lambda: drive.velocity_counts == 2000)
        assert not node.sdo[0x6041].raw & SW_INTERNAL_LIMIT
