"""``nfdrive bench``'s side-by-side cases: every hot path beside its baseline, no timing claims."""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
from pathlib import Path

import pytest

import nfdrive.control.arm as arm_module
from nfdrive import bench, compiled
from nfdrive.kinematics import reference
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.loop import ControlLoop


def test_every_field_and_arm_case_is_timed_beside_its_baseline() -> None:
    rows = bench.field_comparisons(rounds=2) + bench.arm_comparisons(rounds=2)
    pairs = {(row.case, row.baseline) for row in rows}
    assert ("field step, N=360", "dense kernel") in pairs
    assert ("field step, N=360", "np.fft wrappers") in pairs
    assert ("field step, N=5760", "dense kernel") in pairs
    if compiled.kernels() is not None:  # the fast exponentials beside the C library's
        assert ("field step, N=5760", "C library exp") in pairs
        assert ("field step, N=360", "C library exp") not in pairs
    assert ("arm tick, 114 neurons, 10 obstacles", "reference kinematics") in pairs
    assert ("arm forward kinematics, 1 configuration", "reference") in pairs
    for row in rows:
        assert row.case_us["calls"] == row.baseline_us["calls"] > 0
        assert math.isfinite(row.ratio)
        assert row.ratio > 0.0


def test_the_field_scaling_is_timed_as_a_ratio_of_the_two_sizes() -> None:
    ratio = bench.field_scaling(rounds=2)
    assert math.isfinite(ratio)
    assert ratio > 1.0  # 16 times the neurons: no size makes the step cheaper


def test_the_reference_kinematics_are_swapped_in_only_inside() -> None:
    names = vars(arm_module)  # the controller module's globals, which it calls
    fast = names["forward_kinematics"]
    with bench.reference_kinematics():
        assert names["forward_kinematics"] is reference.reference_forward_kinematics
        assert names["inverse_kinematics"] is reference.reference_inverse_kinematics
        assert names["link_clearances"] is reference.reference_link_clearances
    assert names["forward_kinematics"] is fast
    with pytest.raises(RuntimeError), bench.reference_kinematics():
        raise RuntimeError("a failing case")
    assert names["forward_kinematics"] is fast


def test_the_kernel_table_has_both_costs_for_every_size() -> None:
    table = bench.kernel_table(rounds=2)
    assert set(table) == {64, 90, 128, 180, 256, 360, 512}
    assert all(dense > 0.0 and fft > 0.0 for dense, fft in table.values())


def test_both_planar_ticks_are_timed_beside_the_reference_controllers() -> None:
    rows = bench.planar_comparisons(rounds=2)
    assert [row.case.split(",")[0] for row in rows] == [
        "paper controller tick",
        "plus controller tick",
    ]
    assert "points remembered" in rows[1].case  # timed with its memory filled
    for row in rows:
        assert row.baseline == "reference"
        assert row.case_us["calls"] == row.baseline_us["calls"] > 0
        assert math.isfinite(row.ratio)


def test_the_daemon_case_runs_the_daemon_with_and_without_log_and_zenoh() -> None:
    case, base = bench.daemon_comparison(seconds=1.0, rate_hz=100.0)
    assert (case.label, base.label) == ("log and Zenoh", "neither")
    for run in (case, base):
        # One second at 100 Hz: about 100 ticks; a loaded machine may skip some.
        assert 0 < run.ticks <= 110
        assert run.overruns >= 0
        assert 0.0 < run.period_median_ms <= run.period_p99_ms <= run.period_max_ms


def test_the_daemon_cases_run_each_combination_and_the_bare_loop_interleaved() -> None:
    runs = bench.daemon_cases(seconds=1.0, rounds=1, rate_hz=100.0)
    assert list(runs) == list(bench.DAEMON_CASES)
    for label, done in runs.items():
        assert [run.label for run in done] == [label]
        # One second at 100 Hz: about 100 ticks; a loaded machine may skip some.
        assert 0 < done[0].ticks <= 110
        assert 0.0 < done[0].period_median_ms <= done[0].period_p99_ms <= done[0].period_max_ms
        assert done[0].load >= 0.0


def test_a_refused_real_time_case_says_it_ran_on_the_normal_scheduler(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    # The loop's own warning when the scheduler refuses (no CAP_SYS_NICE): what the daemon
    # prints on stderr, and what the bench reads the refusal from.
    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    clock = VirtualClock()
    with caplog.at_level(logging.WARNING):
        ControlLoop(clock, 1_000_000, realtime=True, priority=50).run(
            lambda *args: False, duration_s=0.01
        )
    assert bench.realtime_note(caplog.text) != ""
    assert bench.realtime_note("") == ""  # granted: nothing added

    summary = {
        "ticks": 10,
        "overruns": 0,
        "loop": {"period_median_ms": 10.0, "period_p99_ms": 10.0, "period_max_ms": 10.0},
    }

    def fake_run(args: list[str], **kwargs: object) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(args, 0, json.dumps(summary) + "\n", caplog.text)

    monkeypatch.setattr(subprocess, "run", fake_run)
    run = bench.daemon_run(tmp_path, 100.0, 0.1, log_and_zenoh=True, priority=50)
    assert run.label == "log and Zenoh, SCHED_FIFO 50 refused: ran on the normal scheduler"
    monkeypatch.setattr(
        subprocess,
        "run",
        lambda args, **kwargs: subprocess.CompletedProcess(args, 0, json.dumps(summary), ""),
    )
    run = bench.daemon_run(tmp_path, 100.0, 0.1, log_and_zenoh=True, priority=50)
    assert run.label == "log and Zenoh, SCHED_FIFO 50"
