"""``nfdrive replay``: read the log, replay it, compare, write the summary, the time series and
(with edits) the figures."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import orjson

from nfdrive.errors import ConfigError, LogError
from nfdrive.io.arm.log import ArmLogData
from nfdrive.io.planar.log import LogData
from nfdrive.replay.compare import compare_planar, write_difference_csv
from nfdrive.replay.config import NO_EDITS, Edits
from nfdrive.replay.planar import logged_trace, planar_settings, replay_planar
from nfdrive.replay.source import read_source

__all__ = ["SUMMARY_FILE", "replay"]

#: Written into the output folder.
SUMMARY_FILE = "replay.json"
DIFFERENCE_FILE = "difference.csv"


def replay(
    paths: Sequence[str | os.PathLike[str]],
    out_dir: Path,
    edits: Edits = NO_EDITS,
    *,
    figures: bool | None = None,
) -> dict[str, Any]:
    """Replay a log (or the pieces of a split one) with ``edits``; write ``replay.json``,
    ``difference.csv`` and, when ``figures`` (default: when something is edited), the figures
    into ``out_dir``. Returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    source = read_source(paths, out_dir)
    data = source.data
    if not data.ticks:
        raise LogError(f"{data.path!r} holds no complete tick to replay")
    if isinstance(data, ArmLogData):
        from nfdrive.replay.arm import replay_arm_log

        summary = replay_arm_log(data, edits, out_dir)
    elif isinstance(data, LogData):
        summary = _replay_planar(data, edits, out_dir, edits.any if figures is None else figures)
    else:
        raise ConfigError(f"{data.path}: no replay for a log of kind {type(data).__name__}")
    summary["log"]["files"] = list(source.paths)
    summary["log"]["recovered_copies"] = [list(pair) for pair in source.recovered]
    (out_dir / SUMMARY_FILE).write_bytes(
        orjson.dumps(summary, option=orjson.OPT_INDENT_2 | orjson.OPT_SORT_KEYS)
    )
    return summary


def _replay_planar(data: LogData, edits: Edits, out_dir: Path, figures: bool) -> dict[str, Any]:
    logged_settings = planar_settings(data)
    settings = planar_settings(data, edits) if edits.any else logged_settings
    logged = logged_trace(data)
    replayed = replay_planar(data, settings)
    summary = compare_planar(data, logged, replayed, settings, logged_settings, edits)
    write_difference_csv(data, logged, replayed, out_dir / DIFFERENCE_FILE)
    written = [DIFFERENCE_FILE]
    if figures:
        from nfdrive.replay.figures import write_replay_figures

        written += [path.name for path in write_replay_figures(data, logged, replayed, out_dir)]
    summary["files"] = written
    return summary


def summary_line(summary: dict[str, Any]) -> str:
    """One line for the terminal."""
    log = summary["log"]
    head = f"replayed {log['ticks']} ticks of {log['path']} (nfdrive {log['nfdrive_version']})"
    if summary.get("version_note"):
        head += f" [{summary['version_note']}]"
    resim = summary.get("resim")
    if resim is not None:
        same = "as logged" if resim["reproduces_log_before_from_tick"] else "NOT as logged"
        changes = ", ".join(summary["changes"]) or "no change"
        return (
            f"{head}: re-simulated (closed loop) with {changes} from tick {resim['from_tick']} "
            f"({same} before it): outcome {resim['outcome']}, logged "
            f"{'reached' if resim['logged_summary']['reached'] else 'not reached'}; "
            f"log {resim['log']}"
        )
    if not summary["changes"]:
        if summary["agrees"]:
            verdict = "bit-exact" if summary["exact"] else f"within {summary['tolerance']:g}"
            return f"{head}: {verdict}"
        first = summary["first_divergence"]
        return f"{head}: DIFFERS from tick {first['tick']} ({', '.join(first['fields'])})"
    first = summary["first_divergence"]
    where = "never" if first is None else f"at tick {first['tick']} ({first['time_s']:.2f} s)"
    diff = summary["difference"]
    speed = diff["linear_mps"]["max_abs"]
    outcome = summary["outcome"]
    return (
        f"{head} with {', '.join(summary['changes'])}: first divergence {where}, "
        f"max speed difference {0.0 if speed is None else speed:.3f} m/s, "
        f"outcome logged {outcome['logged']}, replayed {outcome['replayed']['outcome']} "
        "(open loop)"
    )
