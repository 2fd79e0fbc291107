"""``nfdrive bench nav``: every arena of a file, crossed by each planner on the virtual clock.

Each run is the product's service (:class:`~nfdrive.runtime.service.Service`) on a
:class:`~nfdrive.runtime.clock.VirtualClock` with the simulated base, exactly as
``nfdrive sim`` runs it; only the controller may differ. The service builds its own
:class:`~nfdrive.control.PlanarController`; for another planner the runner replaces the
service's ``controller`` attribute after construction and before ``run()`` (any object with
``update(observation, goal, now_ns, period_s) -> PlanarOutput``, ``reset()``, ``params`` and
``directions_rad`` works). The simulated driver is a subclass that also records the true path,
the true clearance (the sensor sees only its field of view, and with odometry the controller
sees only an estimated pose) and the time spent close to an obstacle.

``--realism`` replaces the robot config's sensing with a named profile of
:data:`nfdrive.sim.realism.PROFILES` (``ideal``, ``lidar``, ``robot``, ``sectors``); without it
the config's own settings run, labelled ``config``. ``--scheduler tcp://HOST:PORT`` sends the
runs to a Dask distributed cluster instead of the local process pool
(:mod:`nfdrive.navbench.distributed`); the results file is the same.

Runs are spread over the CPU cores with a process pool; a progress bar goes to stderr, the
table to stdout, everything (per run and totals per planner, field of view and speed) to the
JSON file of ``--out``.
"""

from __future__ import annotations

import argparse
import bisect
import concurrent.futures
import contextlib
import dataclasses
import functools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO, TypeVar

from nfdrive.control import PlanarController
from nfdrive.control.planar import PlanarMode, PlanarOutput
from nfdrive.control.planar_plus import PlanarPlusController, PlusParams
from nfdrive.control.recovery import RecoveringController, RecoveryParams
from nfdrive.control.scan_filter import ScanFilterParams
from nfdrive.control.wrapped import WrappedController, find_wrapped
from nfdrive.errors import ConfigError
from nfdrive.interfaces import Goal2D, PlanarObservation, RobotSpec, VelocityCommand
from nfdrive.kinds.planar import PlanarConfig, wrapped_controller
from nfdrive.navbench.baselines import DwaController, PotentialFieldController, VfhPlusController
from nfdrive.navbench.distributed import Cluster
from nfdrive.navbench.metrics import aggregate, barn_score
from nfdrive.navbench.worlds import generate_set
from nfdrive.resources import config_file
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service
from nfdrive.sim.arena import Arena, load_arena
from nfdrive.sim.driver import SimConfig, SimPlanarDriver
from nfdrive.sim.realism import PROFILES, profile

#: The robot of the BARN benchmark (a Jackal as a 0.25 m disk, 0.5 m/s, 270-degree lidar).
DEFAULT_ROBOT = "barn_nav.toml"
#: ``ARENAS`` of this form are generated worlds: ``generated[:COUNT[:SEED]]``.
GENERATED_PREFIX = "generated"
#: Keep every n-th pose of a run's path in the results (with ``--paths``).
PATH_STRIDE = 5

PLANNERS = ("paper", "plus", "dwa", "vfh", "apf")
T = TypeVar("T")
#: The realism label of a run with the robot config's own sensing (no ``--realism``).
CONFIG_REALISM = "config"
#: "Close to an obstacle": true clearance below this (m); the time spent so is reported.
NEAR_M = 0.05
#: With a dead-reckoned pose the controller aims at this share of the judge's goal tolerance
#: (0.3 m of BARN's 1 m): a controller that stops at the edge of the circle by its estimate
#: stops outside it by the truth as soon as the estimate is off along the path (it was 0.41 m
#: off after BARN's 9 m under part 1's ``robot`` odometry). With a perfect pose it aims at the
#: judge's own circle, as before.
AIM_SHARE = 0.3


def default_robot_path() -> Path:
    """The packaged BARN robot config."""
    return config_file(DEFAULT_ROBOT)


# -- arenas -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ArenaRef:
    """Where one arena comes from: a file (and index in it), or a generated set."""

    source: str
    index: int | None = None
    #: Difficulty rank (BARN's world number, 0-299, is ordered by difficulty), if known.
    world: int | None = None


def resolve_arenas(spec: str) -> list[ArenaRef]:
    """Every arena of ``spec``: a BARN JSON file, a TOML arena, a folder of TOML arenas, or
    ``generated[:COUNT[:SEED]]`` (default 8 worlds, seed 0)."""
    if spec == GENERATED_PREFIX or spec.startswith(GENERATED_PREFIX + ":"):
        parts = spec.split(":")[1:]
        if len(parts) > 2 or not all(p.isdigit() for p in parts):
            raise ConfigError(f"{spec}: expected generated[:COUNT[:SEED]] with integers")
        count = int(parts[0]) if parts else 8
        seed = int(parts[1]) if len(parts) > 1 else 0
        return [ArenaRef(f"{GENERATED_PREFIX}:{count}:{seed}", i) for i in range(count)]
    path = Path(spec)
    if path.is_dir():
        files = sorted(path.glob("*.toml"))
        if not files:
            raise ConfigError(f"{spec}: no *.toml arena in this folder")
        return [ArenaRef(str(f)) for f in files]
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"{spec}: cannot read the arena file: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{spec}: invalid JSON: {exc}") from None
        arenas = data.get("arenas") if isinstance(data, dict) else None
        if not isinstance(arenas, list) or not arenas:
            raise ConfigError(f"{spec}: arenas: expected a non-empty list")
        refs = []
        for i, a in enumerate(arenas):
            world = a.get("world") if isinstance(a, dict) else None
            refs.append(ArenaRef(str(path), i, world if isinstance(world, int) else None))
        load_arena(path, 0)  # validates the format once, here, with the file's own message
        return refs
    load_arena(path)
    return [ArenaRef(str(path))]


def subsample(refs: Sequence[ArenaRef], limit: int | None) -> list[ArenaRef]:
    """At most ``limit`` arenas spread evenly over the list (all of them without a limit)."""
    if limit is None or limit >= len(refs):
        return list(refs)
    step = len(refs) / limit
    return [refs[int(i * step)] for i in range(limit)]


@functools.lru_cache(maxsize=4)
def _generated(count: int, seed: int) -> tuple[Arena, ...]:
    return tuple(generate_set(count, seed))


def load_ref(ref: ArenaRef) -> Arena:
    """The arena a reference points to."""
    if ref.source.startswith(GENERATED_PREFIX + ":"):
        _, count, seed = ref.source.split(":")
        assert ref.index is not None
        return _generated(int(count), int(seed))[ref.index]
    return load_arena(Path(ref.source), ref.index)


# -- planners ---------------------------------------------------------------------------------
P = TypeVar("P")


def _params(kind: type[P], label: str, overrides: str) -> P:
    """``kind`` (a parameter dataclass) with the overrides ``KEY=VALUE:KEY=VALUE`` of a
    planner name's part ``label``; ConfigError naming the part and the key otherwise."""
    fields = {f.name: f.type for f in dataclasses.fields(kind)}  # type: ignore[arg-type]
    changes: dict[str, float | int] = {}
    for item in filter(None, overrides.split(":")):
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise ConfigError(
                f"planner {label}: {item!r}: expected KEY=VALUE, KEY one of {set(fields)}"
            )
        try:
            changes[key] = int(value) if fields[key] in ("int", int) else float(value)
        except ValueError:
            raise ConfigError(f"planner {label}: {key}: expected a number, got {value!r}") from None
    try:
        return kind(**changes)
    except ValueError as exc:
        raise ConfigError(f"planner {label}: {exc}") from None


def make_controller(name: str, config: PlanarConfig, speed_mps: float) -> Any:
    """A fresh controller for planner ``name`` (one of :data:`PLANNERS`; ``plus`` takes
    overrides of :class:`PlusParams` as ``plus:KEY=VALUE:KEY=VALUE``), wrapped by the
    :data:`WRAPPERS` its ``+SUFFIX`` names (``plus+filter+recover``; a suffix takes overrides
    of its parameters the same way, ``+recover:max_attempts=8``). The wrappers are the
    service's ``[scan_filter]`` and ``[recovery]``, put around it by the same function
    (:func:`~nfdrive.kinds.planar.wrapped_controller`: the filter inside, whatever the
    suffixes' order)."""
    name, *wrappers = name.split("+")
    chosen: dict[str, Any] = {}
    for wrapper in wrappers:
        suffix, _, overrides = wrapper.partition(":")
        if suffix not in WRAPPERS:
            raise ConfigError(f"planner suffix +{suffix}: expected one of {', '.join(WRAPPERS)}")
        if suffix in chosen:
            raise ConfigError(f"planner suffix +{suffix}: given twice")
        chosen[suffix] = _params(WRAPPERS[suffix], f"+{suffix}", overrides)
    return wrapped_controller(
        _make_planner(name, config, speed_mps),
        config.robot.radius_m,
        chosen.get("filter"),
        chosen.get("recover"),
    )


#: What a planner's ``+SUFFIX`` wraps it in (its parameters): a scan filter in front, recovery
#: around it.
WRAPPERS: dict[str, type[Any]] = {"filter": ScanFilterParams, "recover": RecoveryParams}


def _make_planner(name: str, config: PlanarConfig, speed_mps: float) -> Any:
    params = dataclasses.replace(config.controller, cruise_speed_mps=speed_mps)
    robot = config.robot
    base, _, overrides = name.partition(":")
    if base == "plus":
        return PlanarPlusController(params, robot, _params(PlusParams, "plus", overrides))
    if overrides:
        raise ConfigError(f"planner {name!r}: only plus takes overrides")
    factories: dict[str, Callable[[], Any]] = {
        "paper": lambda: PlanarController(params, robot),
        "dwa": lambda: DwaController(params, robot, speed_mps),
        "vfh": lambda: VfhPlusController(params, robot, speed_mps),
        "apf": lambda: PotentialFieldController(params, robot, speed_mps),
    }
    if base not in factories:
        raise ConfigError(f"planner {name!r}: expected one of {', '.join(PLANNERS)}")
    return factories[base]()


# -- one run ----------------------------------------------------------------------------------
class TracingDriver(SimPlanarDriver):
    """The simulated base, also recording the true path, the true clearance (at every read)
    and the time spent within :data:`NEAR_M` of an obstacle (read to read)."""

    def __init__(self, config: SimConfig, robot: RobotSpec, *, arena: Arena) -> None:
        super().__init__(config, robot, arena=arena)
        self.path: list[tuple[float, float]] = []
        #: When each pose of :attr:`path` was read (ns).
        self.path_ns: list[int] = []
        self.min_clearance_m = math.inf
        self.near_time_s = 0.0
        self._last_read_ns: int | None = None
        self._last_near = False

    def _read(self, now_ns: int) -> PlanarObservation:
        observation = super()._read(now_ns)
        pose = self.pose  # the truth, not the (odometry) estimate of the observation
        self.path.append((pose.x_m, pose.y_m))
        self.path_ns.append(now_ns)
        clearance = self.arena.world.clearance(pose.x_m, pose.y_m) - self.robot.radius_m
        self.min_clearance_m = min(self.min_clearance_m, clearance)
        if self._last_read_ns is not None and self._last_near:
            self.near_time_s += (now_ns - self._last_read_ns) * 1e-9
        self._last_read_ns, self._last_near = now_ns, clearance < NEAR_M
        return observation


class GoalJudge(WrappedController):
    """The benchmark's judge around the controller, as BARN's ``run.py`` judges a run: the
    run is over when the *true* pose is within the goal's tolerance, whatever the controller
    believes (it then reports REACHED, and the service ends the run).

    With a dead-reckoned pose (odometry errors on) the controller is handed the goal with its
    tolerance scaled by :data:`AIM_SHARE`, so that it drives on into the circle instead of
    stopping at its edge by a drifted estimate; with a perfect pose the estimate is the truth
    and the controller's own verdict is the judge's, tick for tick.
    """

    def __init__(self, inner: Any, driver: SimPlanarDriver) -> None:
        super().__init__(inner)
        self.driver = driver
        self.dead_reckoned = driver.config.realism.odometry.active
        #: Whether the judge ended the run: the true pose within the goal's tolerance.
        self.true_reached = False

    def update(
        self, observation: PlanarObservation, goal: Goal2D, now_ns: int, period_s: float
    ) -> PlanarOutput:
        """The inner controller's tick; REACHED (zero command) once the truth is at the goal."""
        if not self.dead_reckoned:
            out: PlanarOutput = self.inner.update(observation, goal, now_ns, period_s)
            return out
        aim_m = AIM_SHARE * goal.tolerance_m
        out = self.inner.update(
            observation, dataclasses.replace(goal, tolerance_m=aim_m), now_ns, period_s
        )
        truth = self.driver.pose
        if truth.distance_to(goal.x_m, goal.y_m) <= goal.tolerance_m:
            self.true_reached = True
            return dataclasses.replace(out, mode=PlanarMode.REACHED, command=VelocityCommand.zero())
        return out


@dataclass(frozen=True, slots=True)
class Case:
    """One planner, field of view, speed and realism profile."""

    planner: str
    fov_deg: float
    speed_mps: float
    realism: str = CONFIG_REALISM


@dataclass(frozen=True, slots=True)
class Job:
    """One run: an arena, a case, a seed."""

    arena: ArenaRef
    case: Case
    run: int
    robot_config: Path
    log_dir: Path | None = None
    keep_path: bool = False


@functools.lru_cache(maxsize=4)
def _config(path: Path) -> PlanarConfig:
    return load_config(path)


def run_job(job: Job) -> dict[str, Any]:
    """Run one arena with one planner; the result as a JSON-ready dict."""
    arena = load_ref(job.arena)
    case = job.case
    config = _config(job.robot_config)
    options = dataclasses.replace(config.driver_options, fov_deg=case.fov_deg, seed=job.run)
    if case.realism != CONFIG_REALISM:
        level = profile(case.realism)
        options = dataclasses.replace(options, noise_std_m=level.noise_std_m, realism=level.realism)
    service_cfg = config.service
    if arena.timeout_s is not None:
        service_cfg = dataclasses.replace(service_cfg, timeout_s=arena.timeout_s)
    robot = config.robot
    if robot.max_linear_mps < case.speed_mps:
        robot = dataclasses.replace(robot, max_linear_mps=case.speed_mps)
    config = dataclasses.replace(config, driver_options=options, service=service_cfg, robot=robot)
    driver = TracingDriver(options, robot, arena=arena)
    log_path = None
    if job.log_dir is not None:
        label = case.planner.replace(":", "_").replace("=", "")
        realism = "" if case.realism == CONFIG_REALISM else f"-{case.realism}"
        log_path = job.log_dir / (
            f"{arena.name}-{label}-fov{case.fov_deg:g}-v{case.speed_mps:g}{realism}-r{job.run}.mcap"
        )
    judge = GoalJudge(make_controller(case.planner, config, case.speed_mps), driver)
    controller: Any = judge  # a wrapper: its params are the inner controller's (read-only)
    service = Service(
        config, VirtualClock(), log_path=log_path, driver=driver, controller=controller
    )
    result = service.run()
    recovering = find_wrapped(service.controller, RecoveringController)
    # Reached by the judge (the true pose at the goal, which ends the run) or by the
    # controller's own estimate: with odometry drift the robot may stop where it only believes
    # the goal is, and that is no success.
    goal = arena.goal
    true_goal_m = driver.pose.distance_to(goal.x_m, goal.y_m)
    at_goal = judge.true_reached or true_goal_m <= goal.tolerance_m
    success = result.reached and result.outcome.value == "reached" and at_goal
    time_s = result.reach_time_s if result.reach_time_s is not None else result.time_s
    out: dict[str, Any] = {
        "arena": arena.name,
        "source": job.arena.source,
        "index": job.arena.index,
        "world": job.arena.world,
        "planner": case.planner,
        "fov_deg": case.fov_deg,
        "speed_mps": case.speed_mps,
        "realism": case.realism,
        "run": job.run,
        "outcome": result.outcome.value,
        "success": success,
        "time_s": time_s,
        "path_length_m": result.path_length_m,
        "min_clearance_m": driver.min_clearance_m
        if math.isfinite(driver.min_clearance_m)
        else None,
        "near_time_s": driver.near_time_s,
        "recovery_attempts": None if recovering is None else recovering.attempts,
        "gave_up": None if recovering is None else recovering.gave_up,
        "recoveries": None if recovering is None else _recoveries(recovering, driver),
        "true_goal_distance_m": true_goal_m,
        "optimal_time_s": arena.optimal_time_s,
        "score": barn_score(success, time_s, arena.optimal_time_s),
        "ticks": result.ticks,
        "wall_time_s": result.wall_time_s,
        "log": None if log_path is None else str(log_path),
    }
    if job.keep_path:
        out["path"] = [[round(x, 3), round(y, 3)] for x, y in driver.path[::PATH_STRIDE]]
    return out


def _recoveries(recovering: RecoveringController, driver: TracingDriver) -> list[dict[str, Any]]:
    """Every recovery attempt of a run: when it started, what it did, and where the robot truly
    was then (the last pose read at or before the start; the controller's own pose may be an
    estimate)."""
    out = []
    for start_ns, manoeuvre in recovering.log:
        i = max(0, bisect.bisect_right(driver.path_ns, start_ns) - 1)
        x_m, y_m = driver.path[i] if driver.path else (math.nan, math.nan)
        out.append(
            {
                "time_s": start_ns * 1e-9,
                "manoeuvre": manoeuvre.value,
                "x_m": round(x_m, 3),
                "y_m": round(y_m, 3),
            }
        )
    return out


# -- many runs --------------------------------------------------------------------------------
class Progress:
    """A plain-text progress bar on a stream (a line per tenth when it is not a terminal)."""

    WIDTH = 30

    def __init__(self, total: int, stream: TextIO | None, label: str = "nav") -> None:
        self.total = total
        self.stream = stream
        self.label = label
        self.start_ns = time.perf_counter_ns()
        self.tty = bool(stream is not None and stream.isatty())
        self._last_tenth = -1

    def update(self, done: int, failed: int) -> None:
        """Show ``done`` of ``total`` runs, ``failed`` of them without success."""
        if self.stream is None or self.total == 0:
            return
        elapsed = (time.perf_counter_ns() - self.start_ns) / 1e9
        eta = elapsed / done * (self.total - done) if done else math.nan
        filled = round(self.WIDTH * done / self.total)
        bar = "#" * filled + "." * (self.WIDTH - filled)
        text = (
            f"{self.label} [{bar}] {done}/{self.total} runs, {failed} failed, "
            f"{elapsed:.0f} s, eta {eta:.0f} s"
        )
        tenth = 10 * done // self.total
        if self.tty:
            self.stream.write("\r" + text + ("\n" if done == self.total else ""))
        elif tenth != self._last_tenth:
            self._last_tenth = tenth
            self.stream.write(text + "\n")
        self.stream.flush()


def _finished(
    jobs: Sequence[Job], executor: concurrent.futures.Executor | None
) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(index, result)`` of every job as it finishes, on the executor (in this process
    without one)."""
    if executor is None:
        for i, job in enumerate(jobs):
            yield i, run_job(job)
        return
    futures = {executor.submit(run_job, job): i for i, job in enumerate(jobs)}
    for future in concurrent.futures.as_completed(futures):
        yield futures[future], future.result()


def run_jobs(
    jobs: Sequence[Job],
    workers: int = 1,
    progress: TextIO | None = None,
    cluster: Cluster | None = None,
) -> list[dict[str, Any]]:
    """Run every job, on ``workers`` local processes (in this one for 1) or on a Dask
    ``cluster``; results in job order either way."""
    bar = Progress(len(jobs), progress)
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    failed = 0
    with contextlib.ExitStack() as stack:
        executor: concurrent.futures.Executor | None = None
        if cluster is not None:
            executor = cluster.executor()
        elif workers > 1:
            executor = stack.enter_context(
                concurrent.futures.ProcessPoolExecutor(max_workers=workers)
            )
        for done, (i, result) in enumerate(_finished(jobs, executor), start=1):
            results[i] = result
            failed += not result["success"]
            bar.update(done, failed)
    return [r for r in results if r is not None]


#: The keys of a run that name its case, in the order of the tables.
CASE_KEYS = ("planner", "fov_deg", "speed_mps", "realism")


def _grouped(runs: Iterable[Mapping[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in runs:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return [
        {**dict(zip(keys, key, strict=True)), **aggregate(rows)} for key, rows in groups.items()
    ]


def totals(runs: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Aggregates per planner, field of view, speed and realism, in first-seen order."""
    return _grouped(runs, CASE_KEYS)


def per_arena(runs: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Aggregates per arena and case (several runs of one arena)."""
    return _grouped(runs, ("arena", *CASE_KEYS))


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The totals as a Markdown table."""

    def num(value: Any, digits: int) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lines = [
        "| planner | FOV | speed (m/s) | realism | runs | success | reached | collision "
        "| timeout | stopped | score | time (s) | path (m) | min clearance (m) "
        f"| time < {NEAR_M * 100:g} cm (s) |",
        "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
        "| ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['planner']} | {r['fov_deg']:g} | {r['speed_mps']:g} | {r['realism']} "
            f"| {r['runs']} | {r['success']:.3f} | {r['reached']:.3f} | {r['collision']:.3f} "
            f"| {r['timeout']:.3f} "
            f"| {r['stopped']:.3f} | {r['score']:.3f} | {num(r['time_s'], 1)} "
            f"| {num(r['path_length_m'], 1)} | {num(r['worst_clearance_m'], 3)} "
            f"| {num(r['near_time_s'], 2)} |"
        )
    return "\n".join(lines)


# -- command line -----------------------------------------------------------------------------
def _floats(text: str) -> list[float]:
    try:
        values = [float(t) for t in text.split(",") if t]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
    if not values or not all(math.isfinite(v) and v > 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return int(text)


def parser() -> argparse.ArgumentParser:
    """The arguments of ``nfdrive bench nav``."""
    p = argparse.ArgumentParser(
        prog="nfdrive bench nav",
        description="Run every arena of a file with each planner on the virtual clock.",
    )
    p.add_argument(
        "arenas",
        metavar="ARENAS",
        help="BARN JSON file, TOML arena, folder of TOML arenas, or generated[:COUNT[:SEED]]",
    )
    p.add_argument(
        "--robot", type=Path, help=f"robot config (default: the packaged {DEFAULT_ROBOT})"
    )
    p.add_argument("--runs", type=_positive_int, default=1, help="runs per arena (seeds 0..N-1)")
    p.add_argument("--log-dir", type=Path, help="write one MCAP log per run into this folder")
    p.add_argument("--out", type=Path, help="write the results as JSON here")
    p.add_argument(
        "--planner",
        action="append",
        help=f"planner ({', '.join(PLANNERS)}; plus:KEY=VALUE:... for variants); repeatable, "
        "or comma-separated; 'all' for every one (default: paper)",
    )
    p.add_argument("--limit", type=_positive_int, help="at most K arenas, spread over the file")
    p.add_argument("--fov", type=_floats, help="fields of view in degrees, comma-separated")
    p.add_argument("--speed", type=_floats, help="top speeds in m/s, comma-separated")
    p.add_argument("--jobs", type=_positive_int, help="worker processes (default: CPU count)")
    p.add_argument(
        "--realism",
        help=f"sensing and actuation profiles, comma-separated ({', '.join(PROFILES)}; "
        "default: the robot config's own settings)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on this Dask distributed scheduler instead of local processes",
    )
    p.add_argument("--paths", action="store_true", help="keep each run's path in the JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def build_jobs(args: argparse.Namespace) -> list[Job]:
    """The job list for parsed arguments; ConfigError on bad input."""
    robot_path = args.robot if args.robot is not None else default_robot_path()
    config = _config(robot_path)
    if not isinstance(config.driver_options, SimConfig):
        raise ConfigError(f'{config.source}: driver.name: expected "sim" for the benchmark')
    planners: list[str] = []
    for item in args.planner or ["paper"]:
        planners += list(PLANNERS) if item == "all" else [p for p in item.split(",") if p]
    for name in planners:
        make_controller(name, config, config.controller.cruise_speed_mps)
    fovs = args.fov or [config.driver_options.fov_deg]
    if any(f > 360.0 for f in fovs):
        raise ConfigError(f"--fov: expected degrees in (0, 360], got {fovs}")
    speeds = args.speed or [config.controller.cruise_speed_mps]
    if args.log_dir is not None and not args.log_dir.is_dir():
        raise ConfigError(f"--log-dir: {args.log_dir} is not a folder")
    refs = subsample(resolve_arenas(args.arenas), args.limit)
    realisms = [r for r in (args.realism or CONFIG_REALISM).split(",") if r]
    for name in realisms:
        if name != CONFIG_REALISM and name not in PROFILES:
            raise ConfigError(
                f"--realism: {name!r}: expected one of {', '.join(PROFILES)}, {CONFIG_REALISM}"
            )
    cases = [Case(p, f, s, r) for r in realisms for s in speeds for f in fovs for p in planners]
    return [
        Job(ref, case, run, robot_path, args.log_dir, args.paths)
        for case in cases
        for ref in refs
        for run in range(args.runs)
    ]


def main(argv: Sequence[str] | None = None) -> int:
    """``nfdrive bench nav``: 0 when the benchmark ran, 2 on bad input."""
    args = parser().parse_args(argv)
    try:
        jobs = build_jobs(args)
    except ConfigError as exc:
        print(f"nfdrive: error: {exc}", file=sys.stderr)
        return 2
    progress = None if args.quiet else sys.stderr
    start_ns = time.perf_counter_ns()
    if args.scheduler is None:
        workers = args.jobs or os.cpu_count() or 1
        runs = run_jobs(jobs, workers, progress)
    else:
        try:
            cluster = Cluster(args.scheduler)
        except ConfigError as exc:
            print(f"nfdrive: error: {exc}", file=sys.stderr)
            return 2
        with cluster:
            workers = cluster.workers
            runs = run_jobs(jobs, workers, progress, cluster)
    wall_s = (time.perf_counter_ns() - start_ns) / 1e9
    summary = totals(runs)
    print(format_table(summary))
    print(f"{len(runs)} runs in {wall_s:.0f} s on {workers} worker(s)")
    if args.out is not None:
        document = {
            "arenas": args.arenas,
            "robot": str(args.robot or default_robot_path()),
            "limit": args.limit,
            "realism": args.realism or CONFIG_REALISM,
            "scheduler": args.scheduler,
            "wall_time_s": wall_s,
            "workers": workers,
            "totals": summary,
            "per_arena": per_arena(runs),
            "runs": runs,
        }
        args.out.write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    return 0
