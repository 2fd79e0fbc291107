"""``nfdrive bench``: per-call timings of the hot paths, and the recorded simulation rate.

Each case is timed call by call with ``perf_counter_ns`` after a warm-up; the table gives the
median and the 99th percentile. Ratios compare cases measured in the same run, which is what
holds on a shared, noisy machine.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nfdrive.control import PlanarController
from nfdrive.field import (
    DEFAULT_FIELD,
    NeuralField,
    circle_codebook,
    circle_interaction,
    codebook_interaction,
    target_stimulus,
)
from nfdrive.interfaces import Goal2D, PlanarObservation, Pose2D, RangeScan
from nfdrive.io.benchmark import CURRENT_RECORDER, REFERENCE_RECORDER, compare_recorders
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service, create_driver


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


def _field_case(n: int, dense: bool = False) -> Callable[[], object]:
    params = DEFAULT_FIELD
    interaction = (
        codebook_interaction(circle_codebook(n), params.kernel, 2.0 * math.pi / n)
        if dense
        else circle_interaction(n, params.kernel)
    )
    field = NeuralField(params, interaction, n)
    stimulus = target_stimulus(circle_codebook(n), np.array([1.0, 0.3]), 2.0)
    return lambda: field.step(stimulus, 0.02)


def run_benchmarks(*, quick: bool = False, json_path: Path | None = None) -> dict[str, object]:
    """Run every case, print a Markdown table, and return (and optionally write) the results."""
    calls = 500 if quick else 5000
    results: dict[str, dict[str, float]] = {}
    for n in (90, 360, 1440, 5760):
        results[f"field step, N={n}"] = _time_calls(_field_case(n), calls)
    results["field step, N=5760, dense kernel (baseline)"] = _time_calls(
        _field_case(5760, dense=True), max(50, calls // 10)
    )

    config = load_config(None)
    controller = PlanarController(config.controller, config.robot)
    rng = np.random.default_rng(0)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = np.where(rng.random(360) < 0.3, rng.uniform(5.0, 40.0, 360), np.inf)
    obs = PlanarObservation(0, Pose2D(0.0, 0.0, 0.3), 0, RangeScan(0, angles, ranges, 50.0))
    goal = Goal2D(200.0, 50.0, 3.0)
    results["planar controller tick (360 neurons, 360 beams)"] = _time_calls(
        lambda: controller.update(obs, goal, 0, 0.02), calls
    )

    driver = create_driver(config)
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
            results[f"recorder writer thread, per tick (360 neurons, 360 beams), {label}"] = {
                "median_us": recorder.writer_us_per_tick,
                "p99_us": math.nan,
                "calls": recorder.ticks,
            }
        ours = recorders[CURRENT_RECORDER]
        results["recorder.record() on the loop's side"] = {
            "median_us": ours.caller_us_per_record,
            "p99_us": math.nan,
            "calls": ours.ticks,
        }
        for label, log in (("no log", None), ("recording", Path(tmp) / "bench.mcap")):
            service = Service(config, VirtualClock(), log_path=log)
            result = service.run()
            rates[f"virtual-clock run, paper arena, {label} (ticks/s)"] = result.ticks_per_s
    out: dict[str, object] = {"per_call": results, "rates": rates}
    ratio_n = results["field step, N=5760"]["median_us"] / results["field step, N=360"]["median_us"]
    ratio_dense = (
        results["field step, N=5760, dense kernel (baseline)"]["median_us"]
        / results["field step, N=5760"]["median_us"]
    )
    ratio_recorder = recorders[REFERENCE_RECORDER].writer_us_per_tick / ours.writer_us_per_tick
    out["ratios"] = {
        "field N=5760 / N=360": ratio_n,
        "dense / FFT at N=5760": ratio_dense,
        "recorder before / now": ratio_recorder,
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
    print(
        f"field step N=5760 / N=360: {ratio_n:.1f}x; dense kernel / FFT at N=5760: "
        f"{ratio_dense:.1f}x; recorder writer, before / now: {ratio_recorder:.1f}x"
    )
    if json_path is not None:
        json_path.write_text(json.dumps(out, indent=2), encoding="utf-8")
    return out
