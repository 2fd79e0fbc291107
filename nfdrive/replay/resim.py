"""Closed-loop re-simulation from a tick, for logs of ``nfdrive sim``: the world is known, so
the run can be simulated again with the edited controller in charge from ``TICK`` on.

The run is simulated from its start with the log's effective config (arena, seed, limits):
on the virtual clock that reproduces the log tick for tick (checked, and said in the summary).
Two controllers see every observation: the log's, which commands before ``TICK``, and the
edited one, which commands from ``TICK`` on; so the edited controller takes over with the field
it would have had there. Both are built by :func:`nfdrive.kinds.planar.config_controller` and
injected into the service (``Service(controller=...)``), whose safety filter, modes and
outcome rules apply as in any run.
The re-simulated run is written as a log of its own (``resim.mcap``; ``nfdrive analyze`` reads
it) and compared with the logged one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from nfdrive.analysis.common import new_figure, save
from nfdrive.analysis.planar import summarize
from nfdrive.analysis.planar.figures import draw_arena
from nfdrive.control import PlanarOutput
from nfdrive.errors import ConfigError
from nfdrive.interfaces import Goal2D, PlanarObservation
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData
from nfdrive.kinds.planar import PlanarConfig, config_controller
from nfdrive.replay.compare import log_section
from nfdrive.replay.config import Edits, base_dir
from nfdrive.replay.planar import planar_settings
from nfdrive.replay.source import read_source
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import parse_table
from nfdrive.runtime.service import Service

__all__ = ["RESIM_LOG", "resimulate"]

#: The re-simulated run's log, in the output folder.
RESIM_LOG = "resim.mcap"
RESIM_FIGURE = "resim_path.png"


class HandOver:
    """Two controllers fed the same ticks; ``before``'s output is used until the loop time
    reaches ``from_ns``, ``after``'s from then on. Anything else (``params``, the directions)
    is ``before``'s."""

    def __init__(self, before: Any, after: Any, from_ns: int) -> None:
        self.before = before
        self.after = after
        self.from_ns = from_ns

    @property
    def params(self) -> Any:
        """``before``'s parameters (what ``cmd/params`` would set)."""
        return self.before.params

    @params.setter
    def params(self, value: Any) -> None:
        self.before.params = value

    @property
    def directions_rad(self) -> Any:
        """``before``'s field directions (the log's controller: what the header records)."""
        return self.before.directions_rad

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> PlanarOutput:
        """Both controllers' tick; the one in charge answers."""
        first: PlanarOutput = self.before.update(observation, goal, now_ns, period_s)
        second: PlanarOutput = self.after.update(observation, goal, now_ns, period_s)
        return first if now_ns < self.from_ns else second

    def reset(self) -> None:
        """Reset both."""
        self.before.reset()
        self.after.reset()


def _sim_config(data: LogData) -> PlanarConfig:
    header = data.header
    if header.effective_config is None:
        raise ConfigError(
            f"{data.path}: --resim-from: the log records no effective config (nfdrive "
            f"{header.nfdrive_version}), so its world cannot be rebuilt"
        )
    config = parse_table(
        header.effective_config,
        name=f"{data.path} (recorded effective config)",
        base_dir=base_dir(),
        text=header.config_toml,
    )
    if not isinstance(config, PlanarConfig) or config.driver != "sim":
        raise ConfigError(
            f"{data.path}: --resim-from: needs a log of the simulator (driver sim), this one "
            f"drove {config.driver!r}: its world is not known"
        )
    if header.clock.value != "virtual":
        raise ConfigError(
            f"{data.path}: --resim-from: needs a log of nfdrive sim (virtual clock): a "
            "real-time run's world moved with the measured periods, which a re-simulation "
            "does not reproduce"
        )
    return config


def resimulate(
    paths: Sequence[str | os.PathLike[str]], out_dir: Path, edits: Edits, from_tick: int
) -> dict[str, Any]:
    """Simulate the logged run again, the edited controller in charge from ``from_tick``;
    write ``resim.mcap``, its figure and ``replay.json``. Returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    source = read_source(paths, out_dir)
    data = source.data
    if not isinstance(data, LogData):
        raise ConfigError(f"{data.path}: --resim-from: only for logs of a mobile base")
    positions = np.flatnonzero(data.tick == from_tick)
    if not positions.size:
        first, last = int(data.tick[0]), int(data.tick[-1])
        raise ConfigError(f"--resim-from: tick {from_tick} is not in the log ({first}..{last})")
    from_ns = int(data.stamp_ns[positions[0]])
    config = _sim_config(data)
    settings = planar_settings(data, edits)
    log_path = out_dir / RESIM_LOG
    logged = config_controller(config)
    edited = config_controller(settings)
    handover = HandOver(logged, edited, from_ns)
    result = Service(config, VirtualClock(), log_path=log_path, controller=handover).run()
    resim = read_log(log_path, LogData)
    before = data.stamp_ns < from_ns
    count = int(np.count_nonzero(before))
    same = (
        resim.ticks >= count
        and bool(np.array_equal(resim.x_m[:count], data.x_m[:count]))
        and bool(np.array_equal(resim.yaw_rad[:count], data.yaw_rad[:count]))
        and bool(np.array_equal(resim.linear_mps[:count], data.linear_mps[:count]))
    )
    logged_summary = json.loads(summarize(data).to_json())
    resim_summary = json.loads(summarize(resim).to_json())
    figure = _plot(data, resim, positions[0], out_dir / RESIM_FIGURE)
    summary: dict[str, Any] = {
        **log_section(data, "planar", np.arange(data.ticks), settings.origin, edits),
        "open_loop": None,
        "closed_loop": (
            f"closed loop from tick {from_tick}: the world was simulated again, the edited "
            "controller in charge from that tick; before it the log's controller drove"
        ),
        "planner": {"logged": planar_settings(data).planner, "replayed": settings.planner},
        "resim": {
            "from_tick": from_tick,
            "from_time_s": float(data.time_s[positions[0]]),
            "log": str(log_path),
            "reproduces_log_before_from_tick": same,
            "outcome": result.outcome.value,
            "result": result.to_dict(),
            "logged_summary": logged_summary,
            "resim_summary": resim_summary,
        },
        "files": [RESIM_LOG, figure.name],
    }
    summary["log"]["files"] = list(source.paths)
    summary["log"]["recovered_copies"] = [list(pair) for pair in source.recovered]
    (out_dir / "replay.json").write_bytes(
        orjson.dumps(summary, option=orjson.OPT_INDENT_2 | orjson.OPT_SORT_KEYS)
    )
    return summary


def _plot(data: LogData, resim: LogData, start: int, path: Path) -> Path:
    figure = new_figure(7.5, 5.5)
    axes = figure.add_subplot()
    draw_arena(axes, data.header.arena)
    axes.plot(data.x_m, data.y_m, color="tab:blue", linewidth=1.2, label="logged path")
    axes.plot(
        resim.x_m,
        resim.y_m,
        color="tab:red",
        linewidth=1.2,
        linestyle="--",
        label="re-simulated path",
    )
    axes.plot(data.x_m[start], data.y_m[start], "o", color="black", label="hand-over tick")
    axes.set_aspect("equal", adjustable="datalim")
    axes.autoscale_view()
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_title("Closed-loop re-simulation with the edited controller", fontsize="small")
    axes.legend(loc="best", fontsize="x-small")
    return save(figure, path)
