"""The paper's figures of a mobile base (section III, figs. 2-5) from its log, as PNG files
(drawn as :mod:`nfdrive.analysis.common` says)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from nfdrive.analysis.common import new_figure, output_folder, save
from nfdrive.interfaces import FloatArray, WorldGeometry
from nfdrive.io.planar.log import LogData

__all__ = [
    "FIGURE_FILES",
    "draw_arena",
    "field_image",
    "plot_activation",
    "plot_path",
    "plot_peak",
    "plot_stimulus",
    "write_figures",
]

#: File names written by ``write_figures``, in figure order.
FIGURE_FILES = ("fig2_path.png", "fig3_activation.png", "fig4_stimulus.png", "fig5_peak.png")
#: Sensor circles drawn along the path (besides the one at the start).
PATH_SENSOR_CIRCLES = 4
#: At most this many time rows in the field images: more pixels than that only cost time.
MAX_IMAGE_ROWS = 2000


def _figure() -> tuple[Figure, Axes]:
    figure = new_figure(7.0, 4.5)
    return figure, figure.add_subplot()


def draw_arena(axes: Axes, arena: WorldGeometry) -> None:
    """Obstacles, goal (with its tolerance) and start."""
    for x, y, r in arena.circles:
        axes.add_patch(Circle((x, y), r, facecolor="0.6", edgecolor="0.3"))
    for polygon in arena.polygons:
        axes.add_patch(Polygon(polygon, closed=True, facecolor="0.6", edgecolor="0.3"))
    for x1, y1, x2, y2 in arena.segments:
        axes.plot([x1, x2], [y1, y2], color="0.3", linewidth=2.0)
    goal = arena.goal
    axes.add_patch(Circle((goal.x_m, goal.y_m), goal.tolerance_m, color="tab:green", alpha=0.3))
    axes.plot(goal.x_m, goal.y_m, marker="*", color="tab:green", markersize=12, label="goal")
    start = arena.start
    axes.plot(start.x_m, start.y_m, marker="o", color="tab:blue", label="start")


def plot_path(data: LogData, path: Path) -> Path:
    """Fig. 2: arena, start, goal, the driven path and the sensor range along it."""
    figure, axes = _figure()
    arena, header = data.header.arena, data.header
    draw_arena(axes, arena)
    start = arena.start
    if data.ticks:
        axes.plot(data.x_m, data.y_m, color="tab:red", linewidth=1.5, label="path")
        picks = np.linspace(0, data.ticks - 1, PATH_SENSOR_CIRCLES + 1).round().astype(int)
        centres = [(start.x_m, start.y_m)] + [(data.x_m[i], data.y_m[i]) for i in picks[1:]]
    else:
        centres = [(start.x_m, start.y_m)]
    for index, (x, y) in enumerate(centres):
        axes.add_patch(
            Circle(
                (x, y),
                header.range_max_m,
                fill=False,
                linestyle="--",
                edgecolor="tab:orange",
                label="sensor range" if index == 0 else None,
            )
        )
    axes.set_aspect("equal", adjustable="datalim")
    axes.autoscale_view()
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_title(f"Path in arena {arena.name!r}" + (" (recovered log)" if data.recovered else ""))
    axes.legend(loc="best", fontsize="small")
    return save(figure, path)


def _field_image(data: LogData, values: FloatArray, title: str, path: Path) -> Path:
    figure, axes = _figure()
    field_image(figure, axes, data.header.directions_rad, data.time_s, values)
    axes.set_title(title)
    return save(figure, path)


def field_image(
    figure: Figure, axes: Axes, directions_rad: FloatArray, time_s: FloatArray, values: FloatArray
) -> None:
    """``values`` (T, N) as an image over time and direction (degrees), with a colour bar."""
    directions_deg = np.degrees(np.angle(np.exp(1j * directions_rad)))
    order = np.argsort(directions_deg)
    degrees = directions_deg[order]
    ticks = len(time_s)
    if ticks and values.size:
        stride = max(1, math.ceil(ticks / MAX_IMAGE_ROWS))
        image = values[::stride][:, order].T
        half = 0.5 * (degrees[1] - degrees[0]) if len(degrees) > 1 else 0.5
        t_end = float(time_s[-1]) if time_s[-1] > 0 else 1.0
        shown = axes.imshow(
            image,
            origin="lower",
            aspect="auto",
            interpolation="nearest",
            extent=(0.0, t_end, float(degrees[0] - half), float(degrees[-1] + half)),
            cmap="viridis",
        )
        figure.colorbar(shown, ax=axes)
    axes.set_xlabel("time [s]")
    axes.set_ylabel("direction [deg]")


def plot_activation(data: LogData, path: Path) -> Path:
    """Fig. 3: activation of the field over time and direction."""
    return _field_image(data, data.activation, "Field activation", path)


def plot_stimulus(data: LogData, path: Path) -> Path:
    """Fig. 4: stimulus of the field over time and direction."""
    return _field_image(data, data.stimulus, "Stimulus", path)


def plot_peak(data: LogData, path: Path) -> Path:
    """Fig. 5: peak activation over time; below zero the field has no peak (robot stops)."""
    figure, axes = _figure()
    axes.axhline(0.0, color="black", linewidth=0.8, linestyle="--", label="zero")
    axes.plot(data.time_s, data.peak_activation, color="tab:purple", label="peak activation")
    axes.set_xlabel("time [s]")
    axes.set_ylabel("activation")
    axes.set_title("Peak activation")
    axes.legend(loc="best", fontsize="small")
    return save(figure, path)


def write_figures(data: LogData, out_dir: str | os.PathLike[str]) -> tuple[Path, ...]:
    """Write all four figures into ``out_dir`` (created if needed); returns their paths."""
    folder = output_folder(out_dir)
    plots = (plot_path, plot_activation, plot_stimulus, plot_peak)
    return tuple(plot(data, folder / name) for plot, name in zip(plots, FIGURE_FILES, strict=True))
