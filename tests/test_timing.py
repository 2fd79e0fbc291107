"""The loop's deadline and overrun policy, and its clocks (no real sleeping asserted)."""

from __future__ import annotations

import pytest

from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.timing import Deadlines, PeriodStats

MS = 1_000_000


def test_deadlines_stay_on_the_grid_whatever_each_tick_takes() -> None:
    deadlines = Deadlines.starting_at(0, 10 * MS)
    assert deadlines.advance(3 * MS) == 10 * MS
    assert deadlines.advance(19 * MS) == 20 * MS  # a slow tick inside its slot: no drift
    assert deadlines.overruns == 0


def test_an_overrun_is_counted_and_missed_slots_are_skipped_not_replayed() -> None:
    deadlines = Deadlines.starting_at(0, 10 * MS)
    deadlines.advance(1 * MS)  # deadline 10
    # The next tick should end before 20 but ends at 45: slots 20, 30, 40 are gone.
    assert deadlines.advance(45 * MS) == 50 * MS
    assert deadlines.overruns == 1
    assert deadlines.skipped == 3
    assert deadlines.advance(51 * MS) == 60 * MS
    assert deadlines.overruns == 1


def test_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period"):
        Deadlines.starting_at(0, 0)


def test_virtual_clock_jumps_to_deadlines_and_never_goes_back() -> None:
    clock = VirtualClock()
    clock.sleep_until(5 * MS)
    assert clock.now_ns() == 5 * MS
    clock.sleep_until(2 * MS)
    assert clock.now_ns() == 5 * MS


def test_period_statistics() -> None:
    stats = PeriodStats(capacity=100)
    for i in range(200):
        stats.add(10 * MS if i % 50 else 30 * MS, 1 * MS)
    summary = stats.summary()
    assert summary["period_median_ms"] == pytest.approx(10.0)
    assert summary["period_max_ms"] == pytest.approx(30.0)
    assert 10.0 <= summary["period_p99_ms"] <= 30.0


def test_control_loop_ends_by_step_duration_or_timeout() -> None:
    from nfdrive.runtime.loop import ControlLoop

    seen: list[tuple[int, int, int]] = []

    def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
        del work_start
        seen.append((tick, now_ns, period_ns))
        return tick < 4

    end = ControlLoop(VirtualClock(), 10 * MS).run(step)
    assert end.ticks == 4  # the fifth tick said stop
    assert [t for t, _, _ in seen] == [0, 1, 2, 3, 4]
    assert {p for _, _, p in seen} == {10 * MS}  # measured periods on the virtual clock
    assert [n for _, n, _ in seen] == [0, 10 * MS, 20 * MS, 30 * MS, 40 * MS]

    end = ControlLoop(VirtualClock(), 10 * MS).run(lambda *a: True, duration_s=0.1)
    assert (end.ticks, end.timed_out) == (10, False)
    end = ControlLoop(VirtualClock(), 10 * MS).run(lambda *a: True, timeout_s=0.05)
    assert (end.ticks, end.timed_out) == (5, True)


def test_a_real_time_loop_runs_with_a_short_switch_interval_and_frozen_start_up() -> None:
    import gc
    import sys

    from nfdrive.runtime.clock import MonotonicClock
    from nfdrive.runtime.loop import REALTIME_SWITCH_INTERVAL_S, ControlLoop

    before = sys.getswitchinterval()
    seen: list[tuple[float, int]] = []

    def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
        seen.append((sys.getswitchinterval(), gc.get_freeze_count()))
        return tick < 2

    ControlLoop(MonotonicClock(), MS).run(step)
    # While the real-time loop runs: a thread waking to its deadline waits at most 0.5 ms for
    # the GIL, and start-up's objects are out of the collector's way; afterwards as before.
    assert all(interval == REALTIME_SWITCH_INTERVAL_S for interval, _ in seen)
    assert all(frozen > 0 for _, frozen in seen)
    assert sys.getswitchinterval() == before
    assert gc.get_freeze_count() == 0
    # The virtual clock (simulation, tests) leaves the interpreter alone.
    seen.clear()
    ControlLoop(VirtualClock(), MS).run(step)
    assert seen == [(before, 0)] * 3


def test_overlapping_real_time_loops_restore_the_interpreter_when_the_last_ends() -> None:
    import gc
    import sys

    from nfdrive.runtime.loop import REALTIME_SWITCH_INTERVAL_S, realtime_interpreter

    before = sys.getswitchinterval()
    outer, inner = realtime_interpreter(), realtime_interpreter()
    outer.__enter__()
    inner.__enter__()
    outer.__exit__(None, None, None)  # the first loop ends while the second still runs
    assert sys.getswitchinterval() == REALTIME_SWITCH_INTERVAL_S
    assert gc.get_freeze_count() > 0
    inner.__exit__(None, None, None)
    assert sys.getswitchinterval() == before
    assert gc.get_freeze_count() == 0


def _fifo_allowed() -> bool:
    import os
    import threading

    allowed: list[bool] = []

    def probe() -> None:  # on a thread of its own, which ends with whatever it set
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (AttributeError, OSError):
            allowed.append(False)
        else:
            allowed.append(True)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    return allowed[0]


@pytest.mark.skipif(not _fifo_allowed(), reason="this process may not use SCHED_FIFO")
def test_a_real_time_loop_with_a_priority_runs_its_ticks_on_sched_fifo_then_restores() -> None:
    import os
    import threading

    from nfdrive.runtime.clock import MonotonicClock
    from nfdrive.runtime.loop import ControlLoop

    seen: list[tuple[int, int]] = []
    after: list[int] = []

    def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
        seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))
        return tick < 2

    def run() -> None:
        ControlLoop(MonotonicClock(), MS, priority=50).run(step)
        after.append(os.sched_getscheduler(0))

    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    assert seen == [(os.SCHED_FIFO, 50)] * 3
    assert after == [os.SCHED_OTHER]
    # The other threads (here the test's own) were never moved.
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    # Priority 0 (the default) and the virtual clock leave the scheduler alone.
    seen.clear()
    ControlLoop(MonotonicClock(), MS).run(step)
    ControlLoop(VirtualClock(), MS, priority=50).run(step)
    assert seen == [(os.SCHED_OTHER, 0)] * 6


def test_a_refused_realtime_priority_is_a_warning_and_the_loop_runs_on(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import os

    from nfdrive.runtime.clock import MonotonicClock
    from nfdrive.runtime.loop import ControlLoop

    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    ticks: list[int] = []

    def step(tick: int, now_ns: int, period_ns: int, work_start: int) -> bool:
        ticks.append(tick)
        return tick < 2

    with caplog.at_level("WARNING", logger="nfdrive.runtime.loop"):
        ControlLoop(MonotonicClock(), MS, priority=50).run(step)
    assert ticks == [0, 1, 2]
    assert (
        "realtime_priority 50 not set: Operation not permitted (needs CAP_SYS_NICE or "
        "LimitRTPRIO=50); the loop runs on the normal scheduler"
    ) in caplog.text
