"""The fixed-rate loop skeleton shared by every service: clock, absolute deadlines, overruns,
the stop flag, an end after a duration or (virtual clock) a timeout, and the systemd watchdog.

What a tick does is the caller's ``step``; the loop owns when it happens. In real time it also
sets the interpreter up for a loop that must wake on time (:func:`realtime_interpreter`) and,
if asked, puts its thread on the real-time scheduler (:func:`realtime_thread`).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from nfdrive.runtime.clock import Clock, VirtualClock
from nfdrive.runtime.sdnotify import SystemdNotifier
from nfdrive.runtime.timing import Deadlines

#: ``step(tick, now_ns, period_ns, work_start_ns) -> keep going``; ``period_ns`` is the time
#: measured since the previous tick, ``work_start_ns`` a ``perf_counter_ns`` stamp.
Step = Callable[[int, int, int, int], bool]


@dataclass(frozen=True, slots=True)
class LoopEnd:
    """How the loop ended."""

    #: Ticks that asked to go on (the tick that ended the run is not counted).
    ticks: int
    start_ns: int
    end_ns: int
    #: The virtual-clock timeout ran out.
    timed_out: bool


#: The GIL switch interval while a real-time loop runs, s (CPython's default: 5 ms).
REALTIME_SWITCH_INTERVAL_S = 0.0005


@contextlib.contextmanager
def realtime_interpreter(switch_interval_s: float = REALTIME_SWITCH_INTERVAL_S) -> Iterator[None]:
    """The interpreter set up for a loop that must wake on time, restored afterwards.

    * The GIL switch interval: a thread that wakes from its sleep needs the GIL, and while
      another thread runs Python (the recorder's writer, the Zenoh publisher) CPython makes it
      wait up to the switch interval, 5 ms by default, before asking that thread to let go: at
      500 Hz that is two and a half periods. Here 0.5 ms.
    * Start-up's objects frozen (``gc.freeze()``, constant time): a collection of the oldest
      generation walks every object the imports and the set-up made (130 000 in the daemon,
      30-45 ms of CPU each at start-up here); frozen, they are never walked again. The loop
      itself frees what it allocates, so no collection ran in 30 s runs at 500 Hz; this keeps
      one that a slow growth (a longer run) might bring short.
    """
    global _realtime_loops, _previous_switch_interval_s
    # Several services' loops in one process (a fleet, tests): the first sets, the last restores.
    with _realtime_lock:
        if not _realtime_loops:
            _previous_switch_interval_s = sys.getswitchinterval()
            gc.freeze()
            sys.setswitchinterval(switch_interval_s)
        _realtime_loops += 1
    try:
        yield
    finally:
        with _realtime_lock:
            _realtime_loops -= 1
            if not _realtime_loops:
                sys.setswitchinterval(_previous_switch_interval_s)
                gc.unfreeze()


@contextlib.contextmanager
def realtime_thread(priority: int) -> Iterator[str | None]:
    """The calling thread on SCHED_FIFO at ``priority`` (1-99; 0: nothing), restored afterwards;
    yields None, or why the scheduler refused (the thread then stays on the normal one).

    A FIFO thread runs as soon as it wakes, before every normal thread of any process on its
    core (sched(7)), so a busy machine no longer delays the tick: on this project's shared 2-core
    machine it took a 500 Hz loop with log and Zenoh from hundreds of overruns a 10 s run to a
    few (docs/performance.md). Only this thread: the recorder's and Zenoh's threads stay normal.
    Linux lets an unprivileged process do this only with CAP_SYS_NICE or an RLIMIT_RTPRIO of at
    least ``priority`` (systemd's ``LimitRTPRIO=``); the kernel's RT throttling
    (``sched_rt_runtime_us``, 95 % by default) keeps a runaway loop from locking a core.
    """
    if priority == 0:
        yield None
        return
    try:
        previous = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except AttributeError:
        yield "this system has no sched_setscheduler"
        return
    except OSError as exc:
        yield f"{exc.strerror or exc} (needs CAP_SYS_NICE or LimitRTPRIO={priority})"
        return
    try:
        yield None
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, *previous)


_log = logging.getLogger(__name__)
_realtime_lock = threading.Lock()
_realtime_loops = 0
_previous_switch_interval_s = sys.getswitchinterval()


class ControlLoop:
    """Calls ``step`` on a grid of absolute deadlines until it says stop, a duration or timeout
    passes, or :meth:`request_stop` (safe from a signal handler) is called."""

    def __init__(
        self,
        clock: Clock,
        period_ns: int,
        *,
        notifier: SystemdNotifier | None = None,
        realtime: bool | None = None,
        priority: int = 0,
    ) -> None:
        """``realtime``: run in :func:`realtime_interpreter`; None: on any clock but the
        virtual one. ``priority``: a real-time run's thread on SCHED_FIFO at it
        (:func:`realtime_thread`; 0: not)."""
        self.clock = clock
        self.priority = priority
        self.realtime = not isinstance(clock, VirtualClock) if realtime is None else realtime
        self.period_ns = period_ns
        self.notifier = notifier
        self.deadlines = Deadlines.starting_at(clock.now_ns(), period_ns)
        self._stop = threading.Event()

    def request_stop(self) -> None:
        """End after the current tick."""
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        """Whether :meth:`request_stop` was called."""
        return self._stop.is_set()

    def run(
        self,
        step: Step,
        *,
        after: Callable[[int, int], None] | None = None,
        duration_s: float | None = None,
        timeout_s: float | None = None,
    ) -> LoopEnd:
        """Run ticks; ``after(ticks_done, now_ns)`` runs after each tick that goes on."""
        if not self.realtime:
            return self._run(step, after, duration_s, timeout_s)
        with realtime_interpreter(), realtime_thread(self.priority) as refused:
            if refused is not None:
                _log.warning(
                    "realtime_priority %d not set: %s; the loop runs on the normal scheduler",
                    self.priority,
                    refused,
                )
            return self._run(step, after, duration_s, timeout_s)

    def _run(
        self,
        step: Step,
        after: Callable[[int, int], None] | None,
        duration_s: float | None,
        timeout_s: float | None,
    ) -> LoopEnd:
        clock = self.clock
        start_ns = self.deadlines.next_ns - self.period_ns
        end_ns = None if duration_s is None else start_ns + round(duration_s * 1e9)
        timeout_ns = None if timeout_s is None else start_ns + round(timeout_s * 1e9)
        notifier = self.notifier
        watchdog_ns = 0 if notifier is None else notifier.watchdog_interval_ns
        next_watchdog_ns = start_ns
        last_tick_ns = start_ns - self.period_ns
        tick = 0
        timed_out = False
        if notifier is not None:
            notifier.notify("READY=1")
        while not self._stop.is_set():
            now_ns = clock.now_ns()
            if end_ns is not None and now_ns >= end_ns:
                break
            if timeout_ns is not None and now_ns >= timeout_ns:
                timed_out = True
                break
            work_start = time.perf_counter_ns()
            period_ns = now_ns - last_tick_ns
            last_tick_ns = now_ns
            if not step(tick, now_ns, period_ns, work_start):
                break
            tick += 1
            if after is not None:
                after(tick, now_ns)
            if notifier is not None and watchdog_ns and now_ns >= next_watchdog_ns:
                next_watchdog_ns = now_ns + watchdog_ns
                notifier.notify("WATCHDOG=1")
            clock.sleep_until(self.deadlines.advance(clock.now_ns()))
        return LoopEnd(tick, start_ns, clock.now_ns(), timed_out)
