"""The paper's arm figures (section IV, figs. 7-9) from an arm log, as PNG files.

Drawn as :mod:`nfdrive.analysis.common` says (the Agg canvas, no pyplot).

- Fig. 7: the neural-gas codebook on the sphere, its front hemisphere in orthographic view.
- Fig. 8: the movement sequence, the arm's links at a few evenly spaced ticks among the
  obstacles, seen from the top (x-y) and the side (x-z).
- Fig. 9: activation (left column) and stimulus (right column) of the sphere field at a few
  ticks, in the paper's projection: the north pole (+z, up) at the centre, the equator at
  radius 1 and the south pole on the outer circle (radius 2), +x to the right and +y up.
  ``nfdrive.field.sphere.stereographic`` cannot draw that: a true stereographic projection
  sends the south pole to infinity. The radius here grows linearly with the polar angle
  (azimuthal equidistant), which keeps the whole sphere inside the outer circle.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon

from nfdrive.analysis.common import new_figure, output_folder, save
from nfdrive.interfaces import FloatArray
from nfdrive.io.arm.log import ArmLogData
from nfdrive.kinematics.geometry import Obstacles

__all__ = [
    "ARM_FIGURE_FILES",
    "FIELD_SNAPSHOTS",
    "SEQUENCE_SNAPSHOTS",
    "field_ticks",
    "plot_field_projection",
    "plot_sequence",
    "plot_sphere",
    "polar_projection",
    "write_arm_figures",
]

#: File names written by ``write_arm_figures``, in figure order.
ARM_FIGURE_FILES = ("fig7_sphere.png", "fig8_sequence.png", "fig9_field.png")
#: Arm poses drawn in fig. 8.
SEQUENCE_SNAPSHOTS = 6
#: Ticks drawn in fig. 9 unless chosen.
FIELD_SNAPSHOTS = 5
#: Viewing direction of fig. 7 (azimuth from +x, elevation above the x-y plane), degrees.
SPHERE_VIEW_DEG = (-60.0, 20.0)

_OBSTACLE_STYLE = {"facecolor": "0.7", "edgecolor": "0.35", "linewidth": 0.8}


def _recovered(data: ArmLogData) -> str:
    return " (recovered log)" if data.recovered else ""


# --- fig. 7 -------------------------------------------------------------------------------


def _view_basis(azimuth_deg: float, elevation_deg: float) -> FloatArray:
    """``(3, 3)``: rows right, up and towards the viewer of an orthographic view."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    towards = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    up = np.cross(towards, right)
    return np.stack([right, up, towards])


def plot_sphere(codebook: FloatArray, path: Path, *, title: str = "") -> Path:
    """Fig. 7: the codebook's directions on the unit sphere, the hemisphere facing the viewer."""
    figure = new_figure(5.5, 5.5)
    axes = figure.add_subplot()
    basis = _view_basis(*SPHERE_VIEW_DEG)
    axes.add_patch(Circle((0.0, 0.0), 1.0, facecolor="0.96", edgecolor="0.3", linewidth=1.0))
    # Parallels and meridians, hidden behind the sphere.
    t = np.linspace(0.0, 2.0 * math.pi, 361)
    grid: list[FloatArray] = []
    for lat in np.radians([-60.0, -30.0, 0.0, 30.0, 60.0]):
        grid.append(
            np.stack(
                [np.cos(lat) * np.cos(t), np.cos(lat) * np.sin(t), np.full_like(t, np.sin(lat))]
            )
        )
    half = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 181)
    for lon in np.radians(np.arange(0.0, 360.0, 30.0)):
        grid.append(
            np.stack([np.cos(half) * np.cos(lon), np.cos(half) * np.sin(lon), np.sin(half)])
        )
    for line in grid:
        u, w, depth = basis @ line
        visible = depth >= 0.0
        axes.plot(np.where(visible, u, np.nan), np.where(visible, w, np.nan), color="0.75", lw=0.6)
    points = np.asarray(codebook, dtype=np.float64).reshape(-1, 3)
    u, w, depth = basis @ points.T
    front = depth >= 0.0
    axes.scatter(
        u[front],
        w[front],
        s=14.0 + 26.0 * depth[front],
        c=depth[front],
        cmap="Blues",
        vmin=-0.6,
        vmax=1.0,
        edgecolors="navy",
        linewidths=0.5,
        zorder=3,
    )
    axes.set_aspect("equal")
    axes.set_xlim(-1.1, 1.1)
    axes.set_ylim(-1.1, 1.1)
    axes.set_axis_off()
    azimuth, elevation = SPHERE_VIEW_DEG
    axes.set_title(
        title
        or f"Neural sphere: {len(points)} neurons ({int(front.sum())} on the front hemisphere)\n"
        f"viewed from azimuth {azimuth:g} deg, elevation {elevation:g} deg",
        fontsize="medium",
    )
    return save(figure, path)


# --- fig. 8 -------------------------------------------------------------------------------

#: Corner k of a box has the sign of bit i of k along its axis i.
_CORNER_SIGNS = np.array([[1 if i >> k & 1 else -1 for k in range(3)] for i in range(8)])


def _hull(points: FloatArray) -> FloatArray:
    """Convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    ordered = sorted({(float(x), float(y)) for x, y in points})
    if len(ordered) < 3:
        return np.asarray(ordered).reshape(-1, 2)

    def chain(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in pts:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 1e-15:
                    break
                out.pop()
            out.append(p)
        return out[:-1]

    return np.asarray(chain(ordered) + chain(ordered[::-1]))


def _capsule_outline(a: FloatArray, b: FloatArray, radius: float) -> FloatArray | None:
    axis = b - a
    length = float(np.hypot(axis[0], axis[1]))
    if length < 1e-9:
        return None
    normal = np.array([-axis[1], axis[0]]) / length * radius
    return np.array([a + normal, b + normal, b - normal, a - normal])


def _draw_obstacles(axes: Axes, obstacles: Obstacles, plane: tuple[int, int]) -> None:
    i, j = plane
    for row in obstacles.spheres:
        axes.add_patch(Circle((row[i], row[j]), row[3], **_OBSTACLE_STYLE))
    for row in obstacles.capsules:
        a, b, radius = row[[i, j]], row[[3 + i, 3 + j]], float(row[6])
        outline = _capsule_outline(a, b, radius)
        if outline is not None:
            axes.add_patch(Polygon(outline, closed=True, **_OBSTACLE_STYLE))
        for end in (a, b):
            axes.add_patch(Circle((end[0], end[1]), radius, **_OBSTACLE_STYLE))
    boxes = zip(
        obstacles.box_centres, obstacles.box_half_extents, obstacles.box_rotations, strict=True
    )
    for centre, half, rotation in boxes:
        corners = centre + (_CORNER_SIGNS * half) @ rotation.T
        axes.add_patch(Polygon(_hull(corners[:, [i, j]]), closed=True, **_OBSTACLE_STYLE))


def _snapshots(ticks: int, count: int) -> npt.NDArray[np.int64]:
    if ticks == 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.linspace(0, ticks - 1, min(count, ticks)).round().astype(np.int64))


def plot_sequence(data: ArmLogData, path: Path, *, snapshots: int = SEQUENCE_SNAPSHOTS) -> Path:
    """Fig. 8: the arm at evenly spaced ticks among the obstacles, from the top and the side."""
    figure = new_figure(11.0, 5.0)
    header = data.header
    picks = _snapshots(data.ticks, snapshots)
    cmap = colormaps["viridis"]
    time_s = data.time_s
    views = (((0, 1), "top view", "x [m]", "y [m]"), ((0, 2), "side view", "x [m]", "z [m]"))
    for column, (plane, name, xlabel, ylabel) in enumerate(views):
        axes = figure.add_subplot(1, 2, column + 1)
        i, j = plane
        _draw_obstacles(axes, header.obstacles, plane)
        goal = np.asarray(header.goal_m)
        axes.add_patch(
            Circle((goal[i], goal[j]), header.goal_tolerance_m, color="tab:green", alpha=0.3)
        )
        axes.plot(goal[i], goal[j], marker="*", color="tab:green", markersize=12, label="goal")
        if data.ticks:
            flange = data.flange_m
            axes.plot(
                flange[:, i], flange[:, j], color="tab:red", lw=1.0, ls="--", label="flange path"
            )
        for order, index in enumerate(picks):
            share = order / max(len(picks) - 1, 1)
            points = data.points_m[index]
            axes.plot(
                points[:, i],
                points[:, j],
                color=cmap(share),
                lw=2.5,
                marker="o",
                markersize=4,
                label=f"t = {time_s[index]:.2f} s",
                zorder=4,
            )
        axes.set_aspect("equal", adjustable="datalim")
        axes.autoscale_view()
        axes.set_xlabel(xlabel)
        axes.set_ylabel(ylabel)
        axes.set_title(name)
        if column == 1:
            axes.legend(loc="best", fontsize="x-small")
    figure.suptitle(f"Movement sequence of {header.model.name}" + _recovered(data))
    return save(figure, path)


# --- fig. 9 -------------------------------------------------------------------------------


def polar_projection(directions: FloatArray) -> FloatArray:
    """``(n, 2)``: unit directions in fig. 9's projection. The north pole (+z) maps to the
    centre, the equator to radius 1, the south pole to radius 2; the azimuth is kept (+x to the
    right, +y up)."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    radius = np.arccos(np.clip(d[:, 2], -1.0, 1.0)) / (0.5 * math.pi)
    azimuth = np.arctan2(d[:, 1], d[:, 0])  # 0 at the poles, where it does not matter
    out: FloatArray = np.stack([radius * np.cos(azimuth), radius * np.sin(azimuth)], axis=1)
    return out


def field_ticks(data: ArmLogData, ticks: Sequence[int] | None = None) -> npt.NDArray[np.int64]:
    """Row positions of fig. 9: the given tick numbers, or ``FIELD_SNAPSHOTS`` evenly spaced.

    ValueError names the tick numbers the log does not hold.
    """
    if ticks is None:
        return _snapshots(data.ticks, FIELD_SNAPSHOTS)
    position = {int(tick): index for index, tick in enumerate(data.tick)}
    missing = [tick for tick in ticks if int(tick) not in position]
    if missing:
        span = f"{int(data.tick[0])}..{int(data.tick[-1])}" if data.ticks else "none"
        raise ValueError(f"ticks {missing} are not in the log (its ticks: {span})")
    return np.asarray([position[int(tick)] for tick in ticks], dtype=np.int64)


#: Pixels across the disk of a fig. 9 panel.
PROJECTION_PIXELS = 161


def _inverse_projection(pixels: int) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Unit directions ``(pixels, pixels, 3)`` of a square grid over the projected disk, and
    the mask of the pixels inside it (radius <= 2)."""
    axis = np.linspace(-2.0, 2.0, pixels)
    x, y = np.meshgrid(axis, axis)
    radius = np.hypot(x, y)
    polar = 0.5 * math.pi * np.minimum(radius, 2.0)
    azimuth = np.arctan2(y, x)
    directions = np.stack(
        [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=-1
    )
    return directions, radius <= 2.0


def _interpolation_weights(codebook: FloatArray, directions: FloatArray) -> FloatArray:
    """``(P, N)`` normalised weights: a Gaussian of the angle to each neuron, as wide as the
    codebook's mean nearest-neighbour angle, so the image is smooth but keeps each neuron's
    value where it sits (and covers the south pole, unlike a planar triangulation)."""
    cosines = np.clip(codebook @ codebook.T, -1.0, 1.0)
    np.fill_diagonal(cosines, -1.0)
    width = float(np.mean(np.arccos(cosines.max(axis=1)))) if len(codebook) > 1 else 1.0
    angles = np.arccos(np.clip(directions @ codebook.T, -1.0, 1.0))
    weights = np.exp(-0.5 * (angles / max(width, 1e-3)) ** 2)
    weights += 1e-300  # far from every neuron: fall back to an even mean instead of 0 / 0
    out: FloatArray = weights / weights.sum(axis=1, keepdims=True)
    return out


def _draw_projection(
    axes: Axes,
    image: FloatArray,
    xy: FloatArray,
    limits: tuple[float, float],
) -> Any:
    shown = axes.imshow(
        image,
        origin="lower",
        extent=(-2.0, 2.0, -2.0, 2.0),
        cmap="viridis",
        vmin=limits[0],
        vmax=limits[1],
        interpolation="bilinear",
    )
    axes.plot(xy[:, 0], xy[:, 1], linestyle="none", marker=".", color="k", ms=1.5, alpha=0.4)
    for radius, style in ((1.0, "--"), (2.0, "-")):
        axes.add_patch(Circle((0.0, 0.0), radius, fill=False, edgecolor="0.3", ls=style, lw=0.8))
    axes.set_aspect("equal")
    axes.set_xlim(-2.1, 2.1)
    axes.set_ylim(-2.1, 2.1)
    axes.set_axis_off()
    return shown


def _limits(values: FloatArray) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return -1.0, 1.0
    low, high = float(finite.min()), float(finite.max())
    return (low, high) if high > low else (low - 0.5, high + 0.5)


def plot_field_projection(
    data: ArmLogData, path: Path, *, ticks: Sequence[int] | None = None
) -> Path:
    """Fig. 9: activation (left) and stimulus (right) on the projected sphere at a few ticks
    (tick numbers ``ticks``, default evenly spaced); the selected direction is marked.

    Between the neurons the values are interpolated on the sphere (see
    ``_interpolation_weights``); the dots are the neurons.
    """
    rows = field_ticks(data, ticks)
    count = max(len(rows), 1)
    figure = new_figure(5.6, 2.5 * count + 1.2)
    if not len(rows):
        axes = figure.add_subplot()
        axes.text(0.5, 0.5, "no complete tick in the log", ha="center", va="center")
        axes.set_axis_off()
        return save(figure, path)
    codebook = np.asarray(data.header.codebook, dtype=np.float64).reshape(-1, 3)
    xy = polar_projection(codebook)
    directions, inside = _inverse_projection(PROJECTION_PIXELS)
    weights = _interpolation_weights(codebook, directions[inside])
    columns = ((data.activation, "activation"), (data.stimulus, "stimulus"))
    time_s = data.time_s
    for column, (values, name) in enumerate(columns):
        limits = _limits(values[rows])
        shown: Any = None
        column_axes: list[Axes] = []
        for row, index in enumerate(rows):
            axes = figure.add_subplot(count, 2, 2 * row + column + 1)
            column_axes.append(axes)
            image = np.full(inside.shape, np.nan)
            # A neuron without a value (null in the log) leaves its neighbourhood blank.
            image[inside] = weights @ values[index]
            shown = _draw_projection(axes, image, xy, limits)
            selected = int(data.selected_index[index])
            if column == 0 and 0 <= selected < len(xy):
                axes.plot(*xy[selected], marker="x", color="tab:red", ms=9, mew=2)
            if column == 0:
                axes.text(
                    -0.08,
                    0.5,
                    f"tick {int(data.tick[index])}\nt = {time_s[index]:.2f} s\n"
                    f"{data.mode[index].value}",
                    transform=axes.transAxes,
                    ha="right",
                    va="center",
                    fontsize="small",
                )
            if row == 0:
                axes.set_title(name)
        figure.colorbar(shown, ax=column_axes, location="bottom", shrink=0.8, aspect=30)
    figure.suptitle(
        "Sphere field: north pole (+z) at the centre, equator dashed, south pole outer circle;"
        "\n+x right, +y up; x: selected direction" + _recovered(data),
        fontsize="small",
    )
    return save(figure, path)


def write_arm_figures(
    data: ArmLogData, out_dir: str | os.PathLike[str], *, ticks: Sequence[int] | None = None
) -> tuple[Path, ...]:
    """Write figs. 7-9 into ``out_dir`` (created if needed); ``ticks`` are fig. 9's tick
    numbers. Returns the paths."""
    field_ticks(data, ticks)  # a bad choice fails before anything is written
    folder = output_folder(out_dir)
    sphere, sequence, field = (folder / name for name in ARM_FIGURE_FILES)
    return (
        plot_sphere(data.header.codebook, sphere),
        plot_sequence(data, sequence),
        plot_field_projection(data, field, ticks=ticks),
    )
