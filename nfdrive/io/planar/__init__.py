"""A mobile base's records, schemas and log (the planar robot kind's part of ``nfdrive.io``).

``schemas`` (its topics, modes and JSON Schemas), ``records`` (what its loop records and the
JSON encoding, for the log and for Zenoh), ``log`` (its MCAP layout, both ways: what is written,
and :class:`LogData`, what reading gives back), ``synthetic`` (made-up runs for tests).
"""

from nfdrive.io.planar.log import LogData, PlanarLayout, ScanData
from nfdrive.io.planar.records import RunHeader, TickRecord
from nfdrive.io.planar.schemas import CHANNELS, Mode, Topic

__all__ = [
    "CHANNELS",
    "LogData",
    "Mode",
    "PlanarLayout",
    "RunHeader",
    "ScanData",
    "TickRecord",
    "Topic",
]
