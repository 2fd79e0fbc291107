"""Where the loop's results go, for every robot kind: events, the MCAP log, Zenoh, the answers to
``status``, the diagnostics and the status line.

In real time the loop hands over, and never waits: a tick record goes to the recorder's queue
(encoded and written on its thread, :mod:`nfdrive.io.mcap_log`; on the virtual clock, where no
period is kept, it is written on the loop's thread) and to the Zenoh link's publisher thread
(:mod:`nfdrive.io.zenoh_link`, the kind's messages at their rates), an event to both and to the
caller's callback. The log opens at the first tick (the run header needs the first
observation); events before it wait and go in first.

Log-failure policy: a log that fails (disk full, folder removed) is closed and reported (a
``log_failed`` event, ``log_error`` in the diagnostics and the result) and is not reopened;
the robot drives on.

This is the one home of the operator's view: a live view or a replay sink for the same
records would be another consumer here, beside the recorder and the link.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from nfdrive.drivers.base import Driver
from nfdrive.errors import ConfigError, LogError
from nfdrive.io.layouts import LogLayout
from nfdrive.io.live import LiveView
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.messages import ClockKind, EventRecord, Lifecycle, Message
from nfdrive.io.zenoh_access import robot_prefix
from nfdrive.io.zenoh_link import QueryHandler, ZenohLink
from nfdrive.runtime.clock import Clock
from nfdrive.runtime.config import Config
from nfdrive.runtime.kind import AnyKind, ServiceMode
from nfdrive.runtime.timing import Deadlines, PeriodStats

__all__ = ["ServiceView", "Status", "Telemetry", "no_goal_while_idle"]


class ServiceView(Protocol):
    """What the operator's view reads of the service (:class:`~nfdrive.runtime.service.Service`
    is one)."""

    state: Lifecycle
    estop: bool
    paused: bool
    #: The newest tick record (None before the first tick) and the goal aimed at.
    last: Any
    goal: Any
    kind: AnyKind
    driver: Driver[Any, Any]

    @property
    def fault_reason(self) -> str | None:
        """Why the service is in fault, if it is."""
        ...

    @property
    def mode(self) -> str:
        """The service's mode now."""
        ...

    @property
    def deadlines(self) -> Deadlines | None:
        """The loop's deadlines (None before the loop starts)."""
        ...


@dataclass(frozen=True, slots=True)
class Status:
    """A snapshot for status lines: ``where`` and ``motion`` as the kind says them."""

    tick: int
    time_s: float
    where: str
    motion: str
    distance_to_goal_m: float
    peak_activation: float
    mode: str
    state: Lifecycle
    overruns: int
    period_p99_ms: float
    dropped: int
    fault: str | None


def no_goal_while_idle(build: Callable[[Any], Message]) -> Callable[[Any], Message]:
    """The ``state`` message of ``build`` with goal and distance null in mode ``idle``.

    While idle the tick record's goal is only the place the robot holds (the controller needs a
    goal, and the log keeps it so that a replay reads the same ticks): a client must not read a
    goal that nobody gave, as ``status`` says none either (:meth:`RobotKind.status`).
    """

    def state(record: Any) -> Message:
        message = build(record)
        if message["mode"] == ServiceMode.IDLE.value:
            message.update(goal=None, distance_to_goal_m=None)
        return message

    return state


class Telemetry:
    """Events, the recorder, the Zenoh link and the operator's view of one service."""

    #: At most this often the driver's counters go into the log (and once more at the end).
    COUNTERS_PERIOD_NS = 1_000_000_000

    def __init__(
        self,
        config: Config,
        clock: Clock,
        *,
        virtual: bool,
        log_path: Path | None,
        on_event: Callable[[EventRecord], None] | None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.virtual = virtual
        self.log_path = log_path if log_path is not None else config.log.path
        if self.log_path is not None:
            folder = self.log_path.parent
            if not (folder.is_dir() and os.access(folder, os.W_OK)):
                raise ConfigError(
                    f"log: cannot write {self.log_path}: {folder} is not a writable folder"
                )
        self.on_event = on_event
        self.stats = PeriodStats()
        self.recorder: McapRecorder | None = None
        self.link: ZenohLink | None = None
        #: ``[foxglove] listen``: the live view (the log's channels on a Foxglove WebSocket).
        self.live: LiveView | None = None
        #: Why recording stopped, if it failed (the run goes on without a log).
        self.log_error: str | None = None
        self._waiting: list[EventRecord] = []
        self._next_diagnostics_ns = 0
        self._next_counters_ns = 0
        self._counters: dict[str, int | float | str] = {}

    @property
    def waiting_for_goal(self) -> str:
        """What the service says while idle: where it waits for a goal."""
        return f"waiting for a goal on {robot_prefix(self.config.service.robot_id)}/cmd/goal"

    @property
    def dropped(self) -> int:
        """Records the log dropped (a full queue in real time)."""
        return 0 if self.recorder is None else self.recorder.dropped

    def stamp(self, now_ns: int) -> int:
        """A loop time as the log's and Zenoh's times are (Unix ns in real time)."""
        return now_ns + self.clock.log_offset_ns

    # -- what the loop hands over ------------------------------------------------------------
    def event(self, now_ns: int, kind: str, detail: str) -> None:
        """Something that happened: into the log, onto Zenoh, to the caller."""
        record = EventRecord(self.stamp(now_ns), kind, detail)
        if self.recorder is not None:
            self._to_log(lambda recorder: recorder.event(record))
        elif self.log_path is not None:
            self._waiting.append(record)
        if self.live is not None:
            self.live.event(record)
        if self.link is not None:
            self.link.offer_event(record)
        if self.on_event is not None:
            self.on_event(record)

    def health(self, view: ServiceView, period_ns: int, work_start_ns: int) -> dict[str, Any]:
        """The loop's health at the end of a tick's work (the tick record's
        :class:`~nfdrive.io.health.LoopHealth` fields), counted into the period statistics."""
        compute_ns = time.perf_counter_ns() - work_start_ns
        self.stats.add(period_ns, compute_ns)
        deadlines = view.deadlines
        return {
            "period_ns": period_ns,
            "compute_ns": compute_ns,
            "overruns": 0 if deadlines is None else deadlines.overruns,
            "lifecycle": view.state,
            "fault": "e-stop latched" if view.estop else view.fault_reason,
        }

    def tick(
        self,
        record: Any,
        kind: AnyKind,
        observation: Any,
        goal: Any,
    ) -> None:
        """A tick record: into the log (opened now, on the kind's layout with the run header,
        at the first one), to the live view and to Zenoh's publisher."""
        to_open = self.recorder is None and self.log_path is not None
        to_start = self.live is not None and not self.live.started
        if to_open or to_start:
            clock = ClockKind.VIRTUAL if self.virtual else ClockKind.REALTIME
            layout = kind.layout(observation, goal, record.stamp_ns, clock)
            if self.live is not None and to_start:
                self.live.start(layout.header)
            if to_open:
                try:
                    self._open(layout)
                except LogError as exc:
                    self._failed(exc)
        self.log(record)
        if self.live is not None:
            if self.live.failed:  # said at once, not only at shutdown; the run goes on
                self._close_live()
            elif self.recorder is None or self.recorder.on_encoded is None:
                self.live.offer(record)  # else the log's writer hands it over, encoded once
        if self.link is not None:
            self.link.offer(record)

    def log(self, record: Any) -> None:
        """A record into the log only (the stop at shutdown)."""
        self._to_log(lambda recorder: recorder.record(record))

    def driver_notes(self, now_ns: int, driver: Driver[Any, Any], *, final: bool = False) -> None:
        """The driver's warnings as events, and its counters as an event when they changed (at
        most once a second, and once more at the end), so that the log holds them."""
        for text in driver.take_warnings():
            self.event(now_ns, "driver_warning", text)
        if not final and now_ns < self._next_counters_ns:
            return
        self._next_counters_ns = now_ns + self.COUNTERS_PERIOD_NS
        counters = driver.diagnostics()
        if counters and counters != self._counters:
            self._counters = counters
            self.event(now_ns, "driver_counters", json.dumps(counters, sort_keys=True))

    def open_live(self, layout_type: type[LogLayout[Any, Any]]) -> None:
        """The live view on ``[foxglove] listen``, with the channels of ``layout_type``."""
        listen = self.config.foxglove.listen
        assert listen is not None
        self.live = LiveView(listen, layout_type, name=self.config.service.robot_id)

    def _close_live(self) -> None:
        """Close the live view; a failure of its thread becomes an event."""
        live, self.live = self.live, None
        if self.recorder is not None:
            self.recorder.on_encoded = None  # the log's writer stops handing ticks over
        if live is not None:
            try:
                live.close()
            except LogError as exc:
                self.event(self.clock.now_ns(), "live_view_failed", str(exc))

    # -- Zenoh ---------------------------------------------------------------------------------
    def open_link(
        self, handler: QueryHandler, messages: dict[str, Callable[[Any], Message]]
    ) -> None:
        """The daemon's Zenoh session: ``messages`` are the kind's telemetry, by key; ``state``
        carries no goal while idle (:func:`no_goal_while_idle`)."""
        if "state" in messages:
            messages = {**messages, "state": no_goal_while_idle(messages["state"])}
        self.link = ZenohLink(self.config.zenoh, self.config.service.robot_id, handler, messages)

    def share(self, now_ns: int, view: ServiceView) -> Message | None:
        """The status for queries (returned, for the desk) and, at their rate, diagnostics:
        cheap, off the network. Without Zenoh nobody can ask, so nothing is built."""
        if self.link is None:
            return None
        if now_ns >= self._next_diagnostics_ns:
            # Period statistics sort thousands of samples: build them at the publish rate only.
            self._next_diagnostics_ns = now_ns + round(1e9 / self.config.zenoh.diagnostics_hz)
            self.link.offer_diagnostics(self.diagnostics(now_ns, view))
        return self.status_message(view)

    def status_message(self, view: ServiceView) -> Message:
        """What ``status`` answers: the service's state, and the kind's of the newest tick."""
        status: Message = {
            "robot_id": self.config.service.robot_id,
            "kind": view.kind.name,
            "lifecycle": view.state.value,
            "mode": view.mode,
            "fault": view.fault_reason,
            "estop_latched": view.estop,
            "paused": view.paused,
        }
        if view.last is not None:
            status.update(view.kind.status(view.last, view.goal))
        return status

    def diagnostics(self, now_ns: int, view: ServiceView) -> Message:
        """Loop health, driver state and dropped messages (``nfdrive.Diagnostics``)."""
        deadlines = view.deadlines
        return {
            "stamp_ns": self.stamp(now_ns),
            "robot_id": self.config.service.robot_id,
            "lifecycle": view.state.value,
            "fault": view.fault_reason,
            "loop": self.stats.summary(),
            "rate_hz": self.config.service.rate_hz,
            "overruns": 0 if deadlines is None else deadlines.overruns,
            "skipped_ticks": 0 if deadlines is None else deadlines.skipped,
            "driver": {
                "name": self.config.driver,
                "state": view.driver.state.value,
                "counters": view.driver.diagnostics(),
            },
            "log_error": self.log_error,
            "dropped": {
                "log": self.dropped,
                "zenoh": 0 if self.link is None else self.link.dropped,
            },
        }

    def status_line(self, view: ServiceView, tick: int, elapsed_ns: int) -> Status:
        """The current state for a status line."""
        last, kind = view.last, view.kind
        where, motion = ("-", "-") if last is None else kind.describe(last)
        distance, peak = (math.nan, math.nan) if last is None else kind.distance_and_peak(last)
        if view.goal is None:  # idle: the record's goal is only where the robot holds
            distance = math.nan
        return Status(
            tick=tick,
            time_s=elapsed_ns / 1e9,
            where=where,
            motion=motion,
            distance_to_goal_m=distance,
            peak_activation=peak,
            mode=view.mode,
            state=view.state,
            overruns=0 if last is None else last.overruns,
            period_p99_ms=self.stats.summary()["period_p99_ms"],
            dropped=self.dropped,
            fault=view.fault_reason,
        )

    # -- the log -------------------------------------------------------------------------------
    def _open(self, layout: LogLayout[Any, Any]) -> None:
        assert self.log_path is not None
        recorder = McapRecorder(
            self.log_path,
            layout,
            block_when_full=self.virtual,
            # The virtual clock keeps no period: written on the loop's thread, no second thread
            # taking the GIL in turn with it (docs/performance.md, part 9).
            on_caller_thread=self.virtual,
            queue_size=self.config.log.queue_size,
            max_bytes=self.config.log.max_bytes,
            max_duration_s=self.config.log.max_duration_s,
            on_encoded=None if self.live is None else self.live.offer_encoded,
        )
        for event in self._waiting:
            recorder.event(event)
        self._waiting.clear()
        self.recorder = recorder

    def _to_log(self, put: Callable[[McapRecorder], None]) -> None:
        """Hand something to the recorder; a failed log (disk full) never stops the robot."""
        recorder = self.recorder
        if recorder is None:
            return
        try:
            put(recorder)
        except LogError as exc:
            self.recorder = None
            with contextlib.suppress(LogError):  # the failure being handled, reported below
                recorder.close()
            self._failed(exc)

    def _failed(self, exc: LogError) -> None:
        self.log_path = None  # do not reopen: the disk is not going to empty by itself
        self.log_error = str(exc)
        self.event(self.clock.now_ns(), "log_failed", f"recording stopped: {exc}")

    def close(self) -> None:
        """The link, the live view, then the log (what failed at closing is reported, never
        raised)."""
        try:
            if self.link is not None:
                self.link.close()
            self._close_live()
        finally:
            if self.recorder is not None:
                try:
                    self.recorder.close()
                except LogError as exc:
                    self.log_error = str(exc)
                    if self.on_event is not None:
                        self.on_event(EventRecord(0, "log_failed", str(exc)))
