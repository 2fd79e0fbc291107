"""``nfdrive bench``: per-call timings of the hot paths, and the recorded simulation rate.

Each case is timed call by call with ``perf_counter_ns`` after a warm-up; the table gives the
median and the 99th percentile. Ratios compare cases measured in the same run, which is what
holds on a shared, noisy machine.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

import nfdrive.control.arm as arm_control
from nfdrive import compiled
from nfdrive.control import ArmController, ArmControlParams, PlanarController
from nfdrive.control.planar_plus import PlanarPlusController
from nfdrive.control.reference import ReferencePlanarController, ReferencePlanarPlusController
from nfdrive.drivers.base import PlanarDriver
from nfdrive.field import (
    DEFAULT_FIELD,
    CirculantInteraction,
    DenseInteraction,
    Interaction,
    NeuralField,
    circle_codebook,
    circle_interaction,
    codebook_interaction,
    target_stimulus,
)
from nfdrive.field.dynamics import FAST_EXP_MIN_NEURONS
from nfdrive.field.kernel import CIRCULANT_MIN_NEURONS
from nfdrive.interfaces import ArmGoal, ArmObservation, Goal2D, PlanarObservation, Pose2D, RangeScan
from nfdrive.io.benchmark import (
    CURRENT_RECORDER,
    REFERENCE_RECORDER,
    RING_RECORDER,
    compare_recorders,
)
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.kinematics import (
    IIWA14,
    Obstacles,
    branch_of,
    forward_kinematics,
    inverse_kinematics,
    link_clearances,
    reference,
)
from nfdrive.navbench.runner import default_robot_path
from nfdrive.runtime.clock import MonotonicClock, VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.loop import ControlLoop
from nfdrive.runtime.service import Service, create_driver
from nfdrive.runtime.timing import PeriodStats
from nfdrive.sim.arm import FIGURE8


def _time_calls(fn: Callable[[], object], calls: int, warmup: int = 50) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    samples = np.empty(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    return {
        "median_us": float(np.median(samples) / 1e3),
        "p99_us": float(np.percentile(samples, 99) / 1e3),
        "calls": calls,
    }


def _time_interleaved(
    cases: dict[str, Callable[[], object]], rounds: int, inner: int = 5, warmup: int = 20
) -> dict[str, dict[str, float]]:
    """Median and 99th percentile per call of every case, measured side by side.

    Each round calls every case ``inner`` times, the order rotating from round to round, so
    that load from other processes on a shared machine falls on all cases alike and their
    ratios hold even when the absolute numbers drift.
    """
    names = list(cases)
    for name in names:
        for _ in range(warmup):
            cases[name]()
    samples: dict[str, list[int]] = {name: [] for name in names}
    clock = time.perf_counter_ns
    for r in range(rounds):
        shift = r % len(names)
        for name in names[shift:] + names[:shift]:
            fn, out = cases[name], samples[name]
            for _ in range(inner):
                t0 = clock()
                fn()
                out.append(clock() - t0)
    return {
        name: {
            "median_us": float(np.median(values) / 1e3),
            "p99_us": float(np.percentile(values, 99) / 1e3),
            "calls": len(values),
        }
        for name, values in samples.items()
    }


@dataclass(frozen=True, slots=True)
class Comparison:
    """A hot path and its baseline, timed in the same run."""

    case: str
    baseline: str
    case_us: dict[str, float]
    baseline_us: dict[str, float]

    @property
    def ratio(self) -> float:
        """Baseline median over the case's median: how many times faster the case is."""
        return self.baseline_us["median_us"] / self.case_us["median_us"]


def compare(
    case: str, fn: Callable[[], object], baseline: str, base: Callable[[], object], rounds: int
) -> Comparison:
    """``fn`` and its baseline ``base``, timed interleaved (:func:`_time_interleaved`)."""
    timed = _time_interleaved({case: fn, baseline: base}, rounds)
    return Comparison(case, baseline, timed[case], timed[baseline])


def _field(
    n: int, interaction: Interaction, fast_exp_min_neurons: int = FAST_EXP_MIN_NEURONS
) -> Callable[[], object]:
    field = NeuralField(DEFAULT_FIELD, interaction, n, fast_exp_min_neurons=fast_exp_min_neurons)
    stimulus = target_stimulus(circle_codebook(n), np.array([1.0, 0.3]), 2.0)
    return lambda: field.step(stimulus, 0.02)


def _dense(n: int) -> DenseInteraction:
    return codebook_interaction(circle_codebook(n), DEFAULT_FIELD.kernel, 2.0 * math.pi / n)


def field_comparisons(rounds: int) -> list[Comparison]:
    """The field step at several sizes against the dense kernel, against ``np.fft``'s
    Python wrappers (the path before issue 17, kept as the fallback) and, from
    ``FAST_EXP_MIN_NEURONS`` on (compiled), against the C library's exponentials."""
    out = []
    for n in (90, 360, 1440, 5760):
        chosen = circle_interaction(n, DEFAULT_FIELD.kernel)
        step = _field(n, chosen)
        # The dense product at 5760 neurons costs milliseconds: fewer rounds.
        dense_rounds = rounds if n <= 1440 else max(3, rounds // 20)
        out.append(
            compare(f"field step, N={n}", step, "dense kernel", _field(n, _dense(n)), dense_rounds)
        )
        if isinstance(chosen, CirculantInteraction):
            first_row = _dense(n).weights[0]
            wrapped = _field(n, CirculantInteraction(first_row, fast=False))
            out.append(compare(f"field step, N={n}", step, "np.fft wrappers", wrapped, rounds))
        if compiled.kernels() is not None and n >= FAST_EXP_MIN_NEURONS:
            exact = _field(n, circle_interaction(n, DEFAULT_FIELD.kernel), n + 1)
            out.append(compare(f"field step, N={n}", step, "C library exp", exact, rounds))
    return out


def field_scaling(rounds: int) -> float:
    """The field step at N = 5760 over the step at N = 360 (issue 17: within 10x), the two
    timed interleaved with each other, so that the machine's load falls on both alike."""
    timed = _time_interleaved(
        {str(n): _field(n, circle_interaction(n, DEFAULT_FIELD.kernel)) for n in (360, 5760)},
        rounds,
    )
    return timed["5760"]["median_us"] / timed["360"]["median_us"]


def kernel_table(rounds: int) -> dict[int, tuple[float, float]]:
    """Median cost of one kernel application, dense and by FFT, per size (``kernel.py``'s
    ``MEASURED_APPLY_US`` is this table from one run)."""
    out: dict[int, tuple[float, float]] = {}
    for n in (64, 90, 128, 180, 256, 360, 512):
        dense = _dense(n)
        fft = CirculantInteraction(dense.weights[0])
        output = np.random.default_rng(n).random(n)
        timed = _time_interleaved(
            {
                "dense": functools.partial(dense.apply, output),
                "fft": functools.partial(fft.apply, output),
            },
            rounds,
        )
        out[n] = (timed["dense"]["median_us"], timed["fft"]["median_us"])
    return out


def paper_scene() -> tuple[PlanarObservation, Goal2D]:
    """The paper controller's benchmark scene: 360 beams, a third of them hits at 5-40 m, and a
    goal 206 m away (``nfdrive bench``'s planar tick since issue 1)."""
    rng = np.random.default_rng(0)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = np.where(rng.random(360) < 0.3, rng.uniform(5.0, 40.0, 360), np.inf)
    obs = PlanarObservation(0, Pose2D(0.0, 0.0, 0.3), 0, RangeScan(0, angles, ranges, 50.0))
    return obs, Goal2D(200.0, 50.0, 3.0)


#: The ``plus`` tick is timed after this many ticks of a BARN run, with the memories filled.
PLUS_SCENE_TICKS = 100


def plus_scene(config: PlanarConfig) -> tuple[list[PlanarObservation], Goal2D]:
    """The ``plus`` controller's benchmark scene: the observations of the first
    :data:`PLUS_SCENE_TICKS` ticks of ``config``'s simulated robot (the packaged BARN robot:
    the BARN sample's first world, 720 beams over 270 degrees) driven by the ``plus``
    controller, and the arena's goal."""
    driver = create_driver(config)
    assert isinstance(driver, PlanarDriver)
    driver.configure()
    driver.activate()
    goal = driver.suggested_goal()
    assert goal is not None  # a simulated arena has one
    controller = PlanarPlusController(config.controller, config.robot)
    period_ns = config.service.period_ns
    observations = []
    for tick in range(PLUS_SCENE_TICKS):
        observation = driver.read(tick * period_ns)
        observations.append(observation)
        out = controller.update(observation, goal, tick * period_ns, 1e-9 * period_ns)
        driver.write(out.command)
    driver.close()
    return observations, goal


def planar_comparisons(rounds: int) -> list[Comparison]:
    """The paper controller's tick and the ``plus`` controller's, each against the controller as
    it was before issue 17 (:mod:`nfdrive.control.reference`)."""
    config = load_config(None)
    obs, goal = paper_scene()
    paper = PlanarController(config.controller, config.robot)
    paper_before = ReferencePlanarController(config.controller, config.robot)
    rows = [
        compare(
            "paper controller tick, 360 neurons, 360 beams",
            lambda: paper.update(obs, goal, 0, 0.02),
            "reference",
            lambda: paper_before.update(obs, goal, 0, 0.02),
            rounds,
        )
    ]
    barn = load_config(default_robot_path())
    observations, barn_goal = plus_scene(barn)
    period_ns = barn.service.period_ns
    plus = PlanarPlusController(barn.controller, barn.robot)
    plus_before = ReferencePlanarPlusController(barn.controller, barn.robot)
    for controller in (plus, plus_before):  # the same memories in both
        for tick, observation in enumerate(observations):
            controller.update(observation, barn_goal, tick * period_ns, 1e-9 * period_ns)
    last, now_ns, period_s = observations[-1], (len(observations) - 1) * period_ns, 1e-9 * period_ns
    points = plus._points.shape[0]
    rows.append(
        compare(
            f"plus controller tick, BARN world 0 after {len(observations)} ticks "
            f"({points} points remembered)",
            lambda: plus.update(last, barn_goal, now_ns, period_s),
            "reference",
            lambda: plus_before.update(last, barn_goal, now_ns, period_s),
            max(3, rounds // 4),
        )
    )
    return rows


def arm_scene(count: int) -> Obstacles:
    """``count`` obstacles ahead of the fig. 8 arm, spheres, boxes and capsules in turn, none
    touching it (``tools/bench_arm.py``'s scene)."""
    rng = np.random.default_rng(0)
    spheres, boxes, capsules = [], [], []
    for k in range(count):
        x, y, z = rng.uniform([0.7, -0.6, 0.0], [1.0, 0.6, 0.8])
        if k % 3 == 0:
            spheres.append((x, y, z, 0.05))
        elif k % 3 == 1:
            boxes.append((x, y, z, 0.05, 0.05, 0.05))
        else:
            capsules.append((x, y, z, x, y + 0.1, z, 0.03))
    return Obstacles.make(spheres=spheres, boxes=boxes, capsules=capsules)


@contextlib.contextmanager
def reference_kinematics() -> Iterator[None]:
    """The arm controller on the kinematics of before issue 17, while inside.

    For the benchmark's baseline only: it swaps the three functions the controller module
    calls for those of :mod:`nfdrive.kinematics.reference`, and puts them back.
    """
    swaps = {
        "forward_kinematics": reference.reference_forward_kinematics,
        "inverse_kinematics": reference.reference_inverse_kinematics,
        "link_clearances": reference.reference_link_clearances,
    }
    saved = {name: getattr(arm_control, name) for name in swaps}
    for name, fn in swaps.items():
        setattr(arm_control, name, fn)
    try:
        yield
    finally:
        for name, fn in saved.items():
            setattr(arm_control, name, fn)


def arm_comparisons(rounds: int, obstacles: int = 10) -> list[Comparison]:
    """The arm controller's tick and its kinematics against the reference implementation."""
    model = IIWA14
    q0 = FIGURE8.start_rad
    scene = arm_scene(obstacles)
    observation = ArmObservation(0, q0, 0, scene)
    x_m, y_m, z_m = FIGURE8.goal_m
    goal = ArmGoal(x_m, y_m, z_m, 0.01)
    controller = ArmController(ArmControlParams(), model)
    baseline = ArmController(ArmControlParams(), model)

    def reference_tick() -> object:
        with reference_kinematics():
            return baseline.update(observation, goal, 0, 0.01)

    pose = forward_kinematics(model, q0)
    n = controller.params.neurons
    positions = pose.position_m + 0.01 * np.concatenate([controller.codebook, np.zeros((2, 3))])
    angles = np.full(n + 2, float(pose.arm_angle_rad))
    branch = branch_of(q0)
    rotation = pose.rotation
    ref = reference
    kernels = controller.kernels
    return [
        compare(
            f"arm tick, {n} neurons, {scene.count} obstacles",
            lambda: controller.update(observation, goal, 0, 0.01),
            "reference kinematics",
            reference_tick,
            rounds,
        ),
        compare(
            "arm forward kinematics, 1 configuration",
            lambda: forward_kinematics(model, q0, kernels=kernels),
            "reference",
            lambda: ref.reference_forward_kinematics(model, q0),
            rounds,
        ),
        compare(
            f"arm inverse kinematics, {n + 2} poses",
            lambda: inverse_kinematics(model, positions, rotation, angles, branch, kernels=kernels),
            "reference",
            lambda: ref.reference_inverse_kinematics(model, positions, rotation, angles, branch),
            rounds,
        ),
        compare(
            f"arm link clearances, 1 configuration, {scene.count} obstacles",
            lambda: link_clearances(model, pose.points_m, scene, kernels=kernels),
            "reference",
            lambda: ref.reference_link_clearances(model, pose.points_m, scene),
            rounds,
        ),
    ]


# -- the daemon in real time --------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class DaemonRun:
    """One ``nfdrive run`` of the embedded default robot: its loop as the summary reports it."""

    label: str
    rate_hz: float
    seconds: float
    ticks: int
    overruns: int
    period_median_ms: float
    period_p99_ms: float
    period_max_ms: float
    #: The machine's 1-minute load average when the run started (2 cores here).
    load: float = math.nan


def free_port() -> int:
    """A free TCP port on loopback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def daemon_config_text(rate_hz: float, state_hz: float, priority: int = 0) -> str:
    """The embedded default config at another loop and state rate (and its loop's thread on
    SCHED_FIFO at ``priority`` if not 0), its arena path absolute."""
    configs = resources.files("nfdrive") / "configs"
    text = (configs / "default.toml").read_text(encoding="utf-8")
    text = text.replace("realtime_priority = 0", f"realtime_priority = {priority}")
    text = text.replace("rate_hz = 50.0", f"rate_hz = {rate_hz}")
    text = text.replace("state_hz = 20.0", f"state_hz = {state_hz}")
    arena = configs / "arenas" / "paper_fig2.toml"
    return text.replace('"arenas/paper_fig2.toml"', f'"{arena}"')


def daemon_command(
    folder: Path,
    rate_hz: float,
    seconds: float,
    *,
    log_and_zenoh: bool,
    endpoint: str,
    zenoh: bool | None = None,
    priority: int = 0,
) -> list[str]:
    """``nfdrive run`` of the default robot at ``rate_hz`` for ``seconds``, printing its JSON
    summary: with an MCAP log and Zenoh listening on ``endpoint`` (a loopback address; the
    session never scouts), or with neither; ``zenoh`` (if given) says Zenoh apart from the log
    (``log_and_zenoh`` then says the log alone); ``priority``: the loop's SCHED_FIFO priority
    (``[service] realtime_priority``)."""
    zenoh = log_and_zenoh if zenoh is None else zenoh
    name = f"{'log' if log_and_zenoh else 'nolog'}-{'zenoh' if zenoh else 'nozenoh'}-{priority}"
    config = folder / f"daemon-{rate_hz:g}-{name}.toml"
    text = daemon_config_text(rate_hz, min(rate_hz, 100.0), priority)
    config.write_text(text, encoding="utf-8")
    args = [sys.executable, "-m", "nfdrive", "run", str(config), "--duration", str(seconds)]
    args += ["--json", "--listen", endpoint]
    if log_and_zenoh:
        args += ["--log", str(folder / f"daemon-{rate_hz:g}.mcap")]
    return args if zenoh else [*args, "--no-zenoh"]


def daemon_summary(output: str) -> dict[str, object]:
    """The JSON summary ``nfdrive run --json`` prints last."""
    summary: dict[str, object] = json.loads(output.strip().splitlines()[-1])
    return summary


def daemon_run(
    folder: Path,
    rate_hz: float,
    seconds: float,
    *,
    log_and_zenoh: bool,
    zenoh: bool | None = None,
    priority: int = 0,
) -> DaemonRun:
    """One daemon run as its own process (:func:`daemon_command`)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = daemon_command(
        folder,
        rate_hz,
        seconds,
        log_and_zenoh=log_and_zenoh,
        endpoint=endpoint,
        zenoh=zenoh,
        priority=priority,
    )
    load = os.getloadavg()[0]
    done = subprocess.run(args, capture_output=True, text=True, timeout=seconds + 120.0, check=True)
    zenoh = log_and_zenoh if zenoh is None else zenoh
    label = {(True, True): "log and Zenoh", (False, False): "neither"}.get(
        (log_and_zenoh, zenoh), "log only" if log_and_zenoh else "Zenoh only"
    )
    if priority:
        label += f", SCHED_FIFO {priority}" + realtime_note(done.stderr)
    return _daemon_result(label, rate_hz, seconds, daemon_summary(done.stdout), load)


#: What the daemon's loop warns when the scheduler refuses SCHED_FIFO
#: (``nfdrive.runtime.loop.ControlLoop.run``): the loop then runs on the normal scheduler.
REALTIME_REFUSED = "the loop runs on the normal scheduler"


def realtime_note(stderr: str) -> str:
    """What a run's label adds when its loop asked for SCHED_FIFO: nothing if it got it, and
    that it ran without it if the scheduler refused (no CAP_SYS_NICE, no ``LimitRTPRIO=``; the
    daemon's warning on ``stderr``), so a row never claims the real-time scheduler it lacked."""
    return " refused: ran on the normal scheduler" if REALTIME_REFUSED in stderr else ""


def _daemon_result(
    label: str, rate_hz: float, seconds: float, summary: dict[str, object], load: float
) -> DaemonRun:
    loop = summary["loop"]
    assert isinstance(loop, dict)
    ticks, overruns = summary["ticks"], summary["overruns"]
    assert isinstance(ticks, int)
    assert isinstance(overruns, int)
    return DaemonRun(
        label,
        rate_hz,
        seconds,
        ticks,
        overruns,
        float(loop["period_median_ms"]),
        float(loop["period_p99_ms"]),
        float(loop["period_max_ms"]),
        load,
    )


def daemon_comparison(seconds: float, rate_hz: float = 500.0) -> tuple[DaemonRun, DaemonRun]:
    """The daemon at ``rate_hz`` with an MCAP log and Zenoh on loopback, and its baseline in
    the same run: the same daemon with neither (one after the other: side by side they
    would share the two cores)."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        case = daemon_run(folder, rate_hz, seconds, log_and_zenoh=True)
        base = daemon_run(folder, rate_hz, seconds, log_and_zenoh=False)
    return case, base


#: What :func:`daemon_cases` runs: label -> (log, Zenoh, the loop's SCHED_FIFO priority); None
#: is the bare loop.
DAEMON_CASES: dict[str, tuple[bool, bool, int] | None] = {
    "neither": (False, False, 0),
    "Zenoh only": (False, True, 0),
    "log only": (True, False, 0),
    "log and Zenoh": (True, True, 0),
    "log and Zenoh, SCHED_FIFO 50": (True, True, 50),
    "bare loop (the machine's share)": None,
}


def bare_loop(seconds: float, rate_hz: float, busy_ms: float) -> dict[str, object]:
    """The loop alone, as the machine lets it run: :class:`ControlLoop` on the real clock, with
    a step that spins for ``busy_ms`` (the daemon's median compute) and nothing else in the
    process (no threads, no I/O). Its overruns are the machine's (other processes taking the
    cores, the kernel's timer slack), not the daemon's; summarised as ``nfdrive run --json``."""
    clock = MonotonicClock()
    loop = ControlLoop(clock, round(1e9 / rate_hz))
    stats = PeriodStats()
    busy_ns = round(busy_ms * 1e6)

    def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
        stats.add(period_ns, busy_ns)
        while time.perf_counter_ns() - work_start < busy_ns:
            pass
        return True

    end = loop.run(step, duration_s=seconds)
    return {"ticks": end.ticks, "overruns": loop.deadlines.overruns, "loop": stats.summary()}


def bare_loop_run(rate_hz: float, seconds: float, busy_ms: float) -> DaemonRun:
    """:func:`bare_loop` in a process of its own, as the daemon runs."""
    code = (
        "import json, sys; from nfdrive.bench import bare_loop; "
        "print(json.dumps(bare_loop(*map(float, sys.argv[1:]))))"
    )
    args = [sys.executable, "-c", code, str(seconds), str(rate_hz), str(busy_ms)]
    load = os.getloadavg()[0]
    done = subprocess.run(args, capture_output=True, text=True, timeout=seconds + 60.0, check=True)
    label = next(label for label, case in DAEMON_CASES.items() if case is None)
    return _daemon_result(label, rate_hz, seconds, daemon_summary(done.stdout), load)


def daemon_cases(
    seconds: float, rounds: int, rate_hz: float = 500.0, busy_ms: float = 0.3
) -> dict[str, list[DaemonRun]]:
    """Every case of :data:`DAEMON_CASES`, ``rounds`` times, interleaved (the order rotating
    from round to round) so that the machine's load falls on all alike; one process at a time
    (side by side they would share the two cores)."""
    runs: dict[str, list[DaemonRun]] = {label: [] for label in DAEMON_CASES}
    labels = list(DAEMON_CASES)
    with tempfile.TemporaryDirectory() as tmp:
        for index in range(rounds):
            shift = index % len(labels)
            for label in labels[shift:] + labels[:shift]:
                case = DAEMON_CASES[label]
                if case is None:
                    runs[label].append(bare_loop_run(rate_hz, seconds, busy_ms))
                else:
                    log, zenoh, priority = case
                    folder = Path(tmp)
                    runs[label].append(
                        daemon_run(
                            folder,
                            rate_hz,
                            seconds,
                            log_and_zenoh=log,
                            zenoh=zenoh,
                            priority=priority,
                        )
                    )
    return runs


def _daemon_cases_table(runs: dict[str, list[DaemonRun]]) -> None:
    first = next(iter(runs.values()))[0]
    print(
        f"| daemon at {first.rate_hz:g} Hz, {len(next(iter(runs.values())))} x "
        f"{first.seconds:g} s interleaved | ticks | overruns | p99 period (ms) | max (ms) "
        "| load (1 min) |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for label, done in runs.items():
        # The runs' own label: it says when the scheduler refused a case's SCHED_FIFO.
        shown = " / ".join(dict.fromkeys(run.label for run in done)) or label
        print(
            f"| {shown} | {' / '.join(str(r.ticks) for r in done)} "
            f"| {' / '.join(str(r.overruns) for r in done)} "
            f"| {' / '.join(f'{r.period_p99_ms:.2f}' for r in done)} "
            f"| {' / '.join(f'{r.period_max_ms:.1f}' for r in done)} "
            f"| {' / '.join(f'{r.load:.1f}' for r in done)} |"
        )


def _daemon_table(case: DaemonRun, base: DaemonRun) -> None:
    period_ms = 1e3 / case.rate_hz
    print(
        f"| daemon at {case.rate_hz:g} Hz, {case.seconds:g} s | ticks | overruns "
        "| period median (ms) | p99 (ms) | max (ms) | p99 over the period |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for run in (case, base):
        print(
            f"| {run.label} | {run.ticks} | {run.overruns} | {run.period_median_ms:.3f} | "
            f"{run.period_p99_ms:.3f} | {run.period_max_ms:.3f} | "
            f"{run.period_p99_ms / period_ms - 1.0:+.1%} |"
        )
    print(
        f"log and Zenoh against neither: overruns {case.overruns} against {base.overruns}, "
        f"p99 period {case.period_p99_ms / base.period_p99_ms:.2f}x"
    )


def _comparison_table(rows: list[Comparison]) -> None:
    print("| case | median (us) | p99 (us) | baseline, same run | its median (us) | ratio |")
    print("| --- | ---: | ---: | --- | ---: | ---: |")
    for row in rows:
        print(
            f"| {row.case} | {row.case_us['median_us']:.1f} | {row.case_us['p99_us']:.1f} | "
            f"{row.baseline} | {row.baseline_us['median_us']:.1f} | {row.ratio:.2f}x |"
        )


#: How many interleaved rounds of the virtual-clock runs (no log, recording) it takes the median
#: of (``--quick``, full).
VIRTUAL_RUN_ROUNDS = (2, 5)
#: How long each daemon run of :func:`run_benchmarks` lasts (``--quick``, full), s.
DAEMON_SECONDS = (8.0, 60.0)
#: How many interleaved rounds of :data:`DAEMON_CASES` it runs (``--quick``, full).
DAEMON_ROUNDS = (1, 2)


def run_benchmarks(*, quick: bool = False, json_path: Path | None = None) -> dict[str, object]:
    """Run every case, print a Markdown table, and return (and optionally write) the results."""
    calls = 500 if quick else 5000
    # Interleaved cases: rounds of 5 calls per case.
    rounds = 40 if quick else 400
    planar_rows = planar_comparisons(rounds)
    field_rows = field_comparisons(rounds)
    arm_rows = arm_comparisons(max(10, rounds // 8))
    table = kernel_table(rounds)
    results: dict[str, dict[str, float]] = {}
    for row in field_rows:  # a case timed against two baselines: the longer of its runs
        if row.case not in results or row.case_us["calls"] > results[row.case]["calls"]:
            results[row.case] = row.case_us

    config = load_config(None)
    for row in planar_rows:  # the per-call table keeps the controllers' ticks too
        results[row.case] = row.case_us

    driver = create_driver(config)
    assert isinstance(driver, PlanarDriver)
    driver.configure()
    driver.activate()
    clock = [0]

    def sim_tick() -> object:
        clock[0] += config.service.period_ns
        return driver.read(clock[0])

    results["simulator tick (paper arena, 360 beams)"] = _time_calls(sim_tick, calls)
    driver.close()

    rates: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        recorders = compare_recorders(ticks=300 if quick else 2000, rounds=1 if quick else 3)
        for label, recorder in recorders.items():
            # The writer thread's CPU time (its wall time doubles with the machine's load).
            results[f"recorder writer thread CPU, per tick (360 neurons, 360 beams), {label}"] = {
                "median_us": recorder.writer_cpu_us_per_tick,
                "p99_us": math.nan,
                "calls": recorder.ticks,
            }
        ours = recorders[CURRENT_RECORDER]
        results["recorder.record() on the loop's side"] = {
            "median_us": ours.caller_us_per_record,
            "p99_us": math.nan,
            "calls": ours.ticks,
        }
        virtual_runs: dict[str, list[float]] = {"no log": [], "recording": []}
        Service(config, VirtualClock()).run()  # untimed: what the first run in a process loads
        for round_ in range(VIRTUAL_RUN_ROUNDS[0 if quick else 1]):
            # Interleaved, the order alternating: one run's rate moves by 2x with the load.
            for label in sorted(virtual_runs, reverse=bool(round_ % 2)):
                log = None if label == "no log" else Path(tmp) / "bench.mcap"
                result = Service(config, VirtualClock(), log_path=log).run()
                virtual_runs[label].append(result.ticks_per_s)
        for label, done in virtual_runs.items():
            rates[f"virtual-clock run, paper arena, {label} (ticks/s)"] = float(np.median(done))
    daemon_runs = daemon_cases(
        DAEMON_SECONDS[0] if quick else DAEMON_SECONDS[1], DAEMON_ROUNDS[0 if quick else 1]
    )
    daemon, daemon_base = daemon_runs["log and Zenoh"][0], daemon_runs["neither"][0]
    out: dict[str, object] = {"per_call": results, "rates": rates}
    out["daemon"] = [dataclasses.asdict(daemon), dataclasses.asdict(daemon_base)]
    out["daemon_cases"] = {
        label: [dataclasses.asdict(run) for run in done] for label, done in daemon_runs.items()
    }
    ratio_n = field_scaling(rounds)
    comparisons = [*planar_rows, *field_rows, *arm_rows]
    out["comparisons"] = [
        {"case": c.case, "baseline": c.baseline, "ratio": c.ratio, "case_us": c.case_us}
        | {"baseline_us": c.baseline_us}
        for c in comparisons
    ]
    # Where the FFT starts to beat the dense product on this machine, against the table.
    crossover = next(
        (n for n in table if all(table[m][1] < table[m][0] for m in table if m >= n)), None
    )
    out["kernel_apply_us"] = {str(n): {"dense": d, "fft": f} for n, (d, f) in table.items()}
    ratio_recorder = (
        recorders[REFERENCE_RECORDER].writer_cpu_us_per_tick / ours.writer_cpu_us_per_tick
    )
    ratio_ring = recorders[RING_RECORDER].writer_cpu_us_per_tick / ours.writer_cpu_us_per_tick
    out["ratios"] = {
        "field N=5760 / N=360": ratio_n,
        "recorder before / now": ratio_recorder,
        "recorder ring every tick / now": ratio_ring,
    }

    print("| case | median (us) | p99 (us) |")
    print("| --- | ---: | ---: |")
    for name, r in results.items():
        p99 = "-" if math.isnan(r["p99_us"]) else f"{r['p99_us']:.1f}"
        print(f"| {name} | {r['median_us']:.1f} | {p99} |")
    print()
    print("| rate | ticks/s |")
    print("| --- | ---: |")
    for name, value in rates.items():
        print(f"| {name} | {value:.0f} |")
    print()
    _comparison_table(comparisons)
    print()
    _daemon_table(daemon, daemon_base)
    print()
    _daemon_cases_table(daemon_runs)
    print()
    print("| neurons | dense kernel (us) | FFT (us) |")
    print("| ---: | ---: | ---: |")
    for n, (dense_us, fft_us) in table.items():
        print(f"| {n} | {dense_us:.1f} | {fft_us:.1f} |")
    print()
    print(
        f"field step N=5760 / N=360 (interleaved): {ratio_n:.1f}x; "
        f"FFT cheaper from N={crossover} here "
        f"(the table in nfdrive/field/kernel.py switches at N={CIRCULANT_MIN_NEURONS}); "
        f"recorder writer, before / now: {ratio_recorder:.1f}x, the ring every tick / now: "
        f"{ratio_ring:.2f}x"
    )
    if json_path is not None:
        json_path.write_text(json.dumps(out, indent=2), encoding="utf-8")
    return out
