"""The figures of a replay of a mobile base's log: the path with both commands' headings along
it, the activation of both fields over time, and a ribbon plot of the difference."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nfdrive.analysis.common import new_figure, output_folder, save
from nfdrive.analysis.planar.figures import draw_arena, field_image
from nfdrive.geometry import wrap_angles
from nfdrive.io.planar.log import LogData
from nfdrive.io.planar.schemas import Mode
from nfdrive.replay.planar import PlanarTrace

__all__ = ["REPLAY_FIGURE_FILES", "write_replay_figures"]

#: File names written by ``write_replay_figures``, in order.
REPLAY_FIGURE_FILES = ("replay_path.png", "replay_activation.png", "replay_ribbon.png")
#: Heading arrows drawn along the path.
HEADING_ARROWS = 40
_LOGGED, _REPLAYED = "tab:blue", "tab:red"


def _title(label: str) -> str:
    return f"{label} (open loop: the replay cannot change what the robot saw)"


def plot_headings(data: LogData, logged: PlanarTrace, replayed: PlanarTrace, path: Path) -> Path:
    """The logged path, and along it the direction each controller chose (arrows), the ticks
    where only one field had collapsed marked."""
    figure = new_figure(7.5, 5.5)
    axes = figure.add_subplot()
    draw_arena(axes, data.header.arena)
    index = logged.index
    x, y = data.x_m[index], data.y_m[index]
    axes.plot(x, y, color="0.2", linewidth=1.2, label="logged path")
    if len(index):
        span = max(float(np.ptp(x)), float(np.ptp(y)), 1.0)
        length = 0.04 * span
        picks = np.unique(np.linspace(0, len(index) - 1, HEADING_ARROWS).round().astype(int))
        for trace, color, label in (
            (logged, _LOGGED, "logged heading"),
            (replayed, _REPLAYED, "replayed heading"),
        ):
            heading = trace.selected_rad[picks]
            shown = np.isfinite(heading)
            axes.quiver(
                x[picks][shown],
                y[picks][shown],
                length * np.cos(heading[shown]),
                length * np.sin(heading[shown]),
                angles="xy",
                scale_units="xy",
                scale=1.0,
                color=color,
                width=0.004,
                alpha=0.8,
                label=label,
            )
        log_c = np.asarray([m is Mode.COLLAPSED for m in logged.mode])
        rep_c = np.asarray([m is Mode.COLLAPSED for m in replayed.mode])
        for mask, color, label in (
            (log_c & ~rep_c, _LOGGED, "collapsed in the log only"),
            (rep_c & ~log_c, _REPLAYED, "collapsed in the replay only"),
        ):
            if mask.any():
                axes.plot(x[mask], y[mask], "x", color=color, markersize=5, label=label)
    axes.set_aspect("equal", adjustable="datalim")
    axes.autoscale_view()
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_title(_title("Path and chosen directions"), fontsize="small")
    axes.legend(loc="best", fontsize="x-small")
    return save(figure, path)


def plot_activations(data: LogData, logged: PlanarTrace, replayed: PlanarTrace, path: Path) -> Path:
    """Both fields' activation over time and direction, and both peaks."""
    figure = new_figure(7.5, 8.0)
    top, middle, bottom = figure.subplots(3, 1, sharex=True)
    time_s = data.time_s[logged.index]
    directions = data.header.directions_rad
    field_image(figure, top, directions, time_s, logged.activation)
    top.set_title("Logged activation", fontsize="small")
    field_image(figure, middle, directions, time_s, replayed.activation)
    middle.set_title("Replayed activation", fontsize="small")
    bottom.axhline(0.0, color="black", linewidth=0.8, linestyle="--")
    bottom.plot(time_s, logged.peak_activation, color=_LOGGED, label="logged peak")
    bottom.plot(time_s, replayed.peak_activation, color=_REPLAYED, label="replayed peak")
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("peak activation")
    bottom.legend(loc="best", fontsize="x-small")
    figure.suptitle(_title("Field activation"), fontsize="small")
    return save(figure, path)


def plot_ribbon(data: LogData, logged: PlanarTrace, replayed: PlanarTrace, path: Path) -> Path:
    """Speed, turn rate and heading of both over time, the difference filled between them."""
    figure = new_figure(7.5, 7.0)
    speed, turn, heading = figure.subplots(3, 1, sharex=True)
    time_s = data.time_s[logged.index]
    for axes, a, b, unit in (
        (speed, logged.linear_mps, replayed.linear_mps, "speed [m/s]"),
        (turn, logged.angular_radps, replayed.angular_radps, "turn rate [rad/s]"),
    ):
        axes.fill_between(time_s, a, b, color="tab:orange", alpha=0.5, label="difference")
        axes.plot(time_s, a, color=_LOGGED, linewidth=1.0, label="logged")
        axes.plot(time_s, b, color=_REPLAYED, linewidth=1.0, linestyle="--", label="replayed")
        axes.set_ylabel(unit)
        axes.legend(loc="best", fontsize="x-small")
    degrees = np.degrees(wrap_angles(replayed.selected_rad - logged.selected_rad))
    heading.fill_between(
        time_s,
        0.0,
        np.nan_to_num(degrees),
        color="tab:orange",
        alpha=0.6,
        label="replayed - logged",
    )
    heading.axhline(0.0, color="black", linewidth=0.8)
    heading.set_ylabel("heading difference [deg]")
    heading.set_xlabel("time [s]")
    heading.legend(loc="best", fontsize="x-small")
    figure.suptitle(_title("Commands, logged and replayed"), fontsize="small")
    return save(figure, path)


def write_replay_figures(
    data: LogData, logged: PlanarTrace, replayed: PlanarTrace, out_dir: Path
) -> tuple[Path, ...]:
    """Write :data:`REPLAY_FIGURE_FILES` into ``out_dir``."""
    folder = output_folder(out_dir)
    names = REPLAY_FIGURE_FILES
    return (
        plot_headings(data, logged, replayed, folder / names[0]),
        plot_activations(data, logged, replayed, folder / names[1]),
        plot_ribbon(data, logged, replayed, folder / names[2]),
    )
