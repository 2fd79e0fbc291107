"""Analysis of nfdrive logs: the paper's figures and a summary of the run.

``analyze`` reads a log of any kind and hands it to its kind's part: a mobile base's
(:mod:`nfdrive.analysis.planar`, figs. 2-5) or an arm's (:mod:`nfdrive.analysis.arm`, figs.
7-9); both write ``summary.json``. What every kind shares is :mod:`nfdrive.analysis.common`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from nfdrive.analysis.arm import (
    ARM_FIGURE_FILES,
    ArmStopEvent,
    ArmSummary,
    summarize_arm,
    write_arm_figures,
)
from nfdrive.analysis.common import LoopStats, RunSummary
from nfdrive.analysis.planar import FIGURE_FILES, StopEvent, Summary, summarize, write_figures
from nfdrive.errors import LogError
from nfdrive.io.arm.log import ArmLogData
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData

__all__ = [
    "ANALYSES",
    "ARM_FIGURE_FILES",
    "FIGURE_FILES",
    "SUMMARY_FILE",
    "ArmStopEvent",
    "ArmSummary",
    "LoopStats",
    "RunSummary",
    "StopEvent",
    "Summary",
    "analyze",
    "summarize",
    "summarize_arm",
    "write_arm_figures",
    "write_figures",
]

#: Name of the summary written next to the figures.
SUMMARY_FILE = "summary.json"

#: ``analysis(data, out_dir, ticks) -> summary``: what each kind's log gets.
Analysis = Callable[[Any, Path, Sequence[int] | None], RunSummary]


def _planar(data: LogData, out_dir: Path, ticks: Sequence[int] | None) -> RunSummary:
    del ticks  # the planar figures show every tick
    write_figures(data, out_dir)
    return summarize(data)


def _arm(data: ArmLogData, out_dir: Path, ticks: Sequence[int] | None) -> RunSummary:
    summary = summarize_arm(data)  # a bad choice of ticks fails before anything is written
    write_arm_figures(data, out_dir, ticks=ticks)
    return summary


#: Each kind's analysis, by the class of its log.
ANALYSES: dict[type[Any], Analysis] = {LogData: _planar, ArmLogData: _arm}


def analyze(
    log_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    ticks: Sequence[int] | None = None,
) -> RunSummary:
    """Read a log (recovered logs too), write its figures and ``summary.json``; returns the
    summary (a :class:`Summary` for a mobile base's log, an :class:`ArmSummary` for an arm's).

    ``ticks`` chooses the tick numbers of fig. 9 (arm logs; ignored for planar ones):
    ValueError if the log lacks one. Raises LogError if the log cannot be read or the output
    folder cannot be written.
    """
    data = read_log(log_path)
    try:
        summary = ANALYSES[type(data)](data, Path(out_dir), ticks)
        (Path(out_dir) / SUMMARY_FILE).write_text(summary.to_json(), encoding="utf-8")
    except OSError as exc:
        raise LogError(f"cannot write the analysis of {data.path!r} to {out_dir!r}: {exc}") from exc
    return summary
