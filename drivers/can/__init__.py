"""CAN drivers: CiA 402 drives through canopen, a DBC-described range ring through cantools."""

from nfdrive.drivers.can.arm import ArmCounters, CanArmConfig, CanArmDriver, JointConfig
from nfdrive.drivers.can.cia402 import Cia402Drive, DriveMode, DriveUnits
from nfdrive.drivers.can.common import CanLinkOptions, DriveConfig
from nfdrive.drivers.can.diffdrive import CanBaseConfig, CanBaseDriver, RingConfig, WheelConfig
from nfdrive.drivers.can.driver import CanopenDriver
from nfdrive.drivers.can.master import Cia402Master

__all__ = [
    "ArmCounters",
    "CanArmConfig",
    "CanArmDriver",
    "CanBaseConfig",
    "CanBaseDriver",
    "CanLinkOptions",
    "CanopenDriver",
    "Cia402Drive",
    "Cia402Master",
    "DriveConfig",
    "DriveMode",
    "DriveUnits",
    "JointConfig",
    "RingConfig",
    "WheelConfig",
]
