"""An arm's records, schemas and log (the arm robot kind's part of ``nfdrive.io``).

``schemas`` (its topics, modes and JSON Schemas), ``records`` (what its loop records and the
JSON encoding, for the log and for Zenoh), ``log`` (its MCAP layout, both ways: what is written,
and :class:`ArmLogData`, what reading gives back), ``synthetic`` (made-up runs for tests).
"""

from nfdrive.io.arm.log import ArmLayout, ArmLogData
from nfdrive.io.arm.records import ArmRunHeader, ArmTickRecord
from nfdrive.io.arm.schemas import ARM_CHANNELS, ArmLogMode, ArmTopic

__all__ = [
    "ARM_CHANNELS",
    "ArmLayout",
    "ArmLogData",
    "ArmLogMode",
    "ArmRunHeader",
    "ArmTickRecord",
    "ArmTopic",
]
