"""Figures of a benchmark's results: success by world difficulty, paths per planner, and
recovered runs.

``python -m nfdrive.navbench.figures RESULTS.json OUT_DIR [--worlds I,J,K]`` draws the first
two from the JSON of ``nfdrive bench nav --paths --out RESULTS.json``; ``--recovered I,J,K``
draws, instead, one panel per named arena of its first run with recovery attempts: its
obstacles, its true path, and where each attempt started.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure
from matplotlib.patches import Circle

from nfdrive.navbench.runner import PLANNERS, ArenaRef, load_ref

#: BARN worlds are numbered 0-299 by difficulty; bins of this many worlds.
DIFFICULTY_BIN = 50


def _colour(planner: str, order: Sequence[str]) -> str:
    index = order.index(planner) if planner in order else len(order)
    return f"C{index % 10}"


def success_by_difficulty(
    runs: Sequence[Mapping[str, Any]],
    path: Path,
    speed_mps: float | None = None,
    planners: Sequence[str] = PLANNERS,
) -> Path:
    """Success rate per bin of BARN world numbers, one panel per field of view, one line per
    planner (of ``planners``)."""
    groups: dict[float, dict[str, dict[int, list[bool]]]] = {}
    for r in runs:
        if r.get("world") is None or r["planner"] not in planners:
            continue
        if speed_mps is not None and r["speed_mps"] != speed_mps:
            continue
        bins = groups.setdefault(r["fov_deg"], {}).setdefault(r["planner"], {})
        bins.setdefault(int(r["world"]) // DIFFICULTY_BIN, []).append(bool(r["success"]))
    fovs = sorted(groups, reverse=True)
    fig = Figure(figsize=(5 * max(1, len(fovs)), 4.5))
    panels = fig.subplots(1, max(1, len(fovs)), squeeze=False)[0]
    for axes, fov in zip(panels, fovs, strict=False):
        for planner in planners:
            per_bin = groups[fov].get(planner)
            if not per_bin:
                continue
            keys = sorted(per_bin)
            rates = [sum(per_bin[k]) / len(per_bin[k]) for k in keys]
            centres = [(k + 0.5) * DIFFICULTY_BIN for k in keys]
            axes.plot(centres, rates, marker="o", color=_colour(planner, planners), label=planner)
        axes.set_xlabel(f"BARN world number (difficulty rank), bins of {DIFFICULTY_BIN}")
        axes.set_ylabel("success rate")
        axes.set_ylim(-0.02, 1.02)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
        axes.set_title(f"{fov:g} deg field of view")
    title = "Success by world difficulty"
    fig.suptitle(title if speed_mps is None else f"{title}, {speed_mps:g} m/s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def paths(
    runs: Sequence[Mapping[str, Any]],
    path: Path,
    arenas: Sequence[str],
    fov_deg: float,
    speed_mps: float,
    planners: Sequence[str] = PLANNERS,
) -> Path:
    """One panel per arena: its obstacles and each planner's path (runs kept with paths)."""
    fig = Figure(figsize=(4 * len(arenas), 6))
    axes_row = fig.subplots(1, len(arenas), squeeze=False)
    for axes, name in zip(axes_row[0], arenas, strict=True):
        chosen = [
            r
            for r in runs
            if r["arena"] == name
            and r["fov_deg"] == fov_deg
            and r["speed_mps"] == speed_mps
            and r["planner"] in planners
            and r.get("path")
        ]
        if not chosen:
            continue
        _draw_arena(axes, chosen[0])
        for r in sorted(chosen, key=lambda r: planners.index(r["planner"])):
            xy = r["path"]
            mark = "" if r["success"] else f" ({r['outcome']})"
            axes.plot(
                [p[0] for p in xy],
                [p[1] for p in xy],
                lw=1.5,
                color=_colour(r["planner"], planners),
                label=f"{r['planner']}{mark}",
            )
        axes.set_xlabel(name)
        axes.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.04), ncol=2)
    fig.suptitle(f"Paths, {fov_deg:g} deg field of view, {speed_mps:g} m/s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


#: Marker of each recovery manoeuvre where it started (``Manoeuvre.value``): marker, colour,
#: size, filled. A back-out starts where the rotation before it ended, often the same place:
#: a ring around a square shows both.
_MANOEUVRE_MARKERS = {"rotate": ("o", "C1", 11, False), "back_out": ("s", "C3", 5, True)}


def _draw_arena(axes: Any, run: Mapping[str, Any]) -> None:
    """The obstacles, start and goal of ``run``'s arena, and the axes fitted to it."""
    arena = load_ref(ArenaRef(run["source"], run["index"], run["world"]))
    for cx, cy, cr in arena.world.circles:
        axes.add_patch(Circle((cx, cy), cr, color="0.3"))
    for x1, y1, x2, y2 in arena.world.segments:
        axes.plot([x1, x2], [y1, y2], color="0.3", lw=2)
    g = arena.goal
    axes.add_patch(Circle((g.x_m, g.y_m), g.tolerance_m, fill=False, ls=":", color="g"))
    axes.plot(arena.start.x_m, arena.start.y_m, "k^")
    x0, y0, x1, y1 = arena.bounds(0.5)
    axes.set_xlim(x0, x1)
    axes.set_ylim(y0, max(y1, g.y_m + g.tolerance_m + 0.2))
    axes.set_aspect("equal")


def recovered_runs(runs: Sequence[Mapping[str, Any]], path: Path, arenas: Sequence[str]) -> Path:
    """One panel per arena of ``arenas``: its first run (in file order) that made recovery
    attempts and kept its path, with a numbered marker where each attempt started."""
    chosen = []
    for name in arenas:
        for r in runs:
            if r["arena"] == name and r.get("recoveries") and r.get("path"):
                chosen.append(r)
                break
    if not chosen:
        raise ValueError(f"no run with recovery attempts and a path in {', '.join(arenas)}")
    fig = Figure(figsize=(3.4 * len(chosen), 5))
    axes_row = fig.subplots(1, len(chosen), squeeze=False)
    for axes, r in zip(axes_row[0], chosen, strict=True):
        _draw_arena(axes, r)
        xy = r["path"]
        axes.plot([q[0] for q in xy], [q[1] for q in xy], lw=1.2, color="C0", label="true path")
        shown: set[str] = set()
        for k, attempt in enumerate(r["recoveries"], start=1):
            marker, colour, size, filled = _MANOEUVRE_MARKERS.get(
                attempt["manoeuvre"], ("x", "k", 7, True)
            )
            label = attempt["manoeuvre"] if attempt["manoeuvre"] not in shown else None
            shown.add(attempt["manoeuvre"])
            axes.plot(
                attempt["x_m"],
                attempt["y_m"],
                marker,
                color=colour,
                ms=size,
                mfc=colour if filled else "none",
                mew=1.5,
                label=label,
            )
            axes.annotate(
                str(k),
                (attempt["x_m"], attempt["y_m"]),
                textcoords="offset points",
                xytext=(5, 4 + 9 * ((k - 1) % 2)),
                fontsize=7,
            )
        axes.set_xlabel(
            f"{r['arena']}, {r['realism']}, seed {r['run']}\n"
            f"{r['outcome']} in {r['time_s']:.1f} s, {len(r['recoveries'])} attempts",
            fontsize=8,
        )
        axes.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.02), ncol=3)
    first = chosen[0]
    fig.suptitle(
        f"Recovered runs: {first['planner']}, {first['fov_deg']:g} deg, {first['speed_mps']:g} m/s",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """Draw the figures from a results file."""
    p = argparse.ArgumentParser(prog="python -m nfdrive.navbench.figures")
    p.add_argument("results", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--worlds", default="", help="arena names for the path figure, comma-separated")
    p.add_argument("--fov", type=float, default=270.0)
    p.add_argument("--speed", type=float, default=0.5)
    p.add_argument("--prefix", default="benchmark")
    p.add_argument(
        "--recovered",
        default="",
        help="arena names: draw only their first recovered runs (PREFIX_recovered.png)",
    )
    p.add_argument("--realism", help="only the runs of this realism profile")
    args = p.parse_args(argv)
    runs = json.loads(args.results.read_text(encoding="utf-8"))["runs"]
    if args.realism is not None:
        runs = [r for r in runs if r.get("realism") == args.realism]
    args.out.mkdir(parents=True, exist_ok=True)
    recovered = [n for n in args.recovered.split(",") if n]
    if recovered:
        recovered_runs(runs, args.out / f"{args.prefix}_recovered.png", recovered)
        return 0
    success_by_difficulty(runs, args.out / f"{args.prefix}_success.png", args.speed)
    names = [n for n in args.worlds.split(",") if n]
    if not names:
        seen = sorted({str(r["arena"]) for r in runs})
        names = [seen[int(i * (len(seen) - 1) / 2)] for i in range(3)] if seen else []
    if names:
        paths(runs, args.out / f"{args.prefix}_paths.png", names, args.fov, args.speed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["main", "paths", "recovered_runs", "success_by_difficulty"]
