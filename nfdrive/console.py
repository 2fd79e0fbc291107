"""What ``nfdrive run`` tells its operator: a start-up banner, one line per event, status lines
while something changes or moves, and the library's log records, journald-friendly.

Two streams: **stdout** carries the status lines and the final summary (what a script reads,
``--json`` included); **stderr** carries the story: the banner, one line per event, warnings
from the drivers (through :mod:`logging`), errors. Under systemd, when a stream is connected to
the journal (``JOURNAL_STREAM`` names its device and inode, systemd.exec(5)), each line starts
with its syslog priority in the form ``<N>`` that journald reads off a stream (sd-daemon(3):
``SD_ERR`` 3, ``SD_WARNING`` 4, ``SD_INFO`` 6), and carries no time stamp of its own (the
journal adds one).
"""

from __future__ import annotations

import logging
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from nfdrive import __version__
from nfdrive.io.messages import EventRecord
from nfdrive.io.zenoh_access import robot_prefix
from nfdrive.io.zenoh_link import ZenohSettings
from nfdrive.kinds.arm import ArmConfig
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.runtime.config import Config
from nfdrive.runtime.telemetry import Status

#: sd-daemon(3) priorities.
SD_ERR = 3
SD_WARNING = 4
SD_INFO = 6
SD_DEBUG = 7

#: Event kinds printed at a higher priority than info. Not printed: ``driver_warning`` (the
#: driver already logged it through :mod:`logging`), ``driver_counters`` (a JSON blob at most
#: once a second, for the log and the monitor) and ``outcome_reached`` (the ``reached`` line of
#: the same tick says it).
_EVENT_PRIORITY = {
    "fault": SD_ERR,
    "reset_failed": SD_ERR,
    "log_failed": SD_ERR,
    "outcome_collision": SD_ERR,
    "outcome_fault": SD_ERR,
    "estop": SD_WARNING,
    "refused": SD_WARNING,
    "collapsed": SD_WARNING,
    "outcome_timeout": SD_WARNING,
    "outcome_stopped": SD_WARNING,
}
_QUIET_EVENTS = frozenset({"driver_warning", "driver_counters", "outcome_reached"})


def to_journal(stream: TextIO) -> bool:
    """Whether ``stream`` is the journal's stream for this service (systemd.exec(5): compare
    ``JOURNAL_STREAM``'s ``device:inode`` with the stream's ``fstat``)."""
    value = os.environ.get("JOURNAL_STREAM", "")
    device, _, inode = value.partition(":")
    try:
        info = os.fstat(stream.fileno())
        return (info.st_dev, info.st_ino) == (int(device), int(inode))
    except (ValueError, OSError):  # not set, malformed, or a stream without a descriptor
        return False


class _JournalFormatter(logging.Formatter):
    """``<N>message``: the record's level as an sd-daemon(3) priority prefix."""

    def format(self, record: logging.LogRecord) -> str:
        level = record.levelno
        priority = (
            SD_ERR
            if level >= logging.ERROR
            else SD_WARNING
            if level >= logging.WARNING
            else SD_INFO
            if level >= logging.INFO
            else SD_DEBUG
        )
        return f"<{priority}>{super().format(record)}"


def setup_logging(stream: TextIO | None = None) -> logging.Handler:
    """One handler on the root logger for every library's records, on stderr: warnings and
    above, nfdrive's own info too. The drivers' messages name themselves (``nfdrive: mavlink:
    waiting for ...``), so the text is the message alone; under journald with its priority.
    Returns the handler (tests remove it)."""
    out = sys.stderr if stream is None else stream
    handler = logging.StreamHandler(out)
    handler.setFormatter(
        _JournalFormatter("%(message)s") if to_journal(out) else logging.Formatter("%(message)s")
    )
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level == logging.NOTSET or root.level > logging.WARNING:
        root.setLevel(logging.WARNING)
    logging.getLogger("nfdrive").setLevel(logging.INFO)
    return handler


def banner(config: Config, *, log_path: Path | None, zenoh: bool, goal: object | None) -> str:
    """The start-up line: version, config, robot id, driver, control rate and controller,
    the goal (or that it starts idle), where the command plane listens and connects, and the
    log."""
    plane = "zenoh off"
    if zenoh and config.zenoh.enabled:
        plane = f"zenoh {_endpoints(config)}"
    return (
        f"nfdrive {__version__}: config {config.source}, robot {config.service.robot_id}, "
        f"driver {_driver(config)}, {config.service.rate_hz:g} Hz, controller "
        f"{_controller(config)}; goal {_goal(config, goal)}; {plane}; "
        f"log {log_path if log_path is not None else 'off'}"
    )


def plan(config: Config, goal: object | None, driver_lines: tuple[str, ...]) -> str:
    """What ``nfdrive run CONFIG`` will do, in plain words (``nfdrive check``): the kind, the
    driver with its endpoints and the guards it sets on the device, the rate and the stale-data
    limit, the goal, the log, Zenoh, the live view, the robot's limits. ``goal``: the config's
    or the driver's (None: it starts idle); ``driver_lines``: the driver's own description."""
    service = config.service
    lines = [
        f"{config.source}: ok: robot {service.robot_id}, driver {config.driver}, "
        f"{service.rate_hz:g} Hz; what nfdrive run does:"
    ]

    def say(key: str, text: str) -> None:
        lines.append(f"  {key:<10}{text}")

    say("kind", f"{_kind(config)}, controller {_controller(config)}")
    say("driver", _driver(config))
    for line in driver_lines:
        say("", line)
    say(
        "rate",
        f"{service.rate_hz:g} Hz, a tick every {1e3 / service.rate_hz:g} ms; an observation "
        f"older than {service.max_observation_age_s:g} s stops the robot (fault)",
    )
    if service.realtime_priority:
        say("", f"the loop's thread on SCHED_FIFO at priority {service.realtime_priority}")
    say("goal", _goal(config, goal))
    say("log", _log(config))
    z = config.zenoh
    if z.enabled:
        say("zenoh", f"{_endpoints(config)}; multicast scouting off")
        say("", f"commands and telemetry under {robot_prefix(service.robot_id)}/; {_access(z)}")
    else:
        say("zenoh", "off: no goals, commands or telemetry over the network")
    listen = config.foxglove.listen
    say("live view", "off" if listen is None else f"Foxglove WebSocket on ws://{listen}")
    for line in _limits(config):
        say("limits", line)
    return "\n".join(lines)


def _kind(config: Config) -> str:
    if isinstance(config, PlanarConfig):
        return "mobile base (differential drive)"
    return f"arm ({config.driver_options.model})"


def _driver(config: Config) -> str:
    source = config.range_source
    return config.driver if source is None else f"{config.driver}, ranges from {source[0]}"


def _controller(config: Config) -> str:
    if isinstance(config, PlanarConfig):
        return "paper" if config.plus is None else "plus"
    return "arm"


def _goal(config: Config, goal: object | None) -> str:
    if goal is None:
        key = f"{robot_prefix(config.service.robot_id)}/cmd/goal"
        return f"none: starts idle and waits for a goal on {key}"
    return str(goal)


def _endpoints(config: Config) -> str:
    z = config.zenoh
    listen = ", ".join(z.listen) or "nowhere"
    connect = ", ".join(z.connect) or "nothing"
    return f"{z.mode.value} listening on {listen}, connecting to {connect}"


def _access(z: ZenohSettings) -> str:
    parts = []
    if z.user is not None or z.credentials_file is not None:
        parts.append(f"usrpwd authentication{'' if z.user is None else f' as {z.user}'}")
    if z.tls_root_ca is not None:
        parts.append("TLS")
    if z.operators or z.viewers:
        operators = ", ".join(z.operators) or "none"
        viewers = ", ".join(z.viewers) or "none"
        parts.append(f"access control: operators {operators}, viewers {viewers}")
    return "; ".join(parts) if parts else "no authentication (loopback only)"


def _log(config: Config) -> str:
    log = config.log
    if log.path is None:
        return "off (nfdrive run --log PATH records one)"
    pieces = []
    if log.max_bytes is not None:
        pieces.append(f"{log.max_bytes / 1e6:g} MB")
    if log.max_duration_s is not None:
        pieces.append(f"{log.max_duration_s:g} s")
    rotation = f"a new piece every {' or '.join(pieces)}" if pieces else "one file, no rotation"
    return f"MCAP to {log.path}, {rotation}"


def _limits(config: Config) -> tuple[str, ...]:
    if isinstance(config, PlanarConfig):
        r = config.robot
        return (
            f"radius {r.radius_m:g} m, at most {r.max_linear_mps:g} m/s and "
            f"{r.max_angular_radps:g} rad/s, accelerating at {r.max_linear_accel_mps2:g} m/s^2 "
            f"and {r.max_angular_accel_radps2:g} rad/s^2",
            f"cruise speed {config.controller.cruise_speed_mps:g} m/s",
        )
    assert isinstance(config, ArmConfig)
    controller = config.controller
    return (
        f"the flange at {controller.cruise_speed_mps:g} m/s, keeping {controller.clearance_m:g} "
        "m from the obstacles; joint targets beyond the model's limits are refused",
    )


@dataclass
class Console:
    """Prints ``nfdrive run``'s lines; ``event`` and ``status`` are the service's callbacks.

    The ``opening`` line (the :func:`banner`) comes with the service's ``start`` event, once the
    driver and the command plane are up: a start-up that fails stays one line, its error."""

    out: TextIO
    err: TextIO
    opening: str | None = None

    def __post_init__(self) -> None:
        self._journal_out = to_journal(self.out)
        self._journal_err = to_journal(self.err)
        self._last_key: tuple[object, ...] | None = None
        self._started = False

    def story(self, text: str, priority: int = SD_INFO) -> None:
        """One line of the story on stderr (the banner, an event, a signal)."""
        prefix = f"<{priority}>" if self._journal_err else ""
        print(f"{prefix}{text}", file=self.err, flush=True)

    def event(self, event: EventRecord) -> None:
        """One line per event (goal, stop, resume, e-stop, reset, fault, reached, ...)."""
        if event.kind in _QUIET_EVENTS or (event.kind == "shutdown" and not self._started):
            return
        if event.kind == "start":
            self._started = True
            if self.opening is not None:
                self.story(self.opening)
        detail = f": {event.detail}" if event.detail else ""
        self.story(f"nfdrive: {event.kind}{detail}", _EVENT_PRIORITY.get(event.kind, SD_INFO))

    def status(self, status: Status) -> None:
        """A status line while the robot moves or something in it changes; silence while it
        stands still and nothing changes (where the robot is and how it moves, as its kind
        says them, to the precision printed)."""
        key = (status.mode, status.state, status.fault, status.where, status.motion)
        if key == self._last_key:
            return
        self._last_key = key
        fault = f" fault: {status.fault}" if status.fault else ""
        prefix = f"<{SD_INFO}>" if self._journal_out else ""
        # No distance without a goal (idle, or no tick yet): "none", not "nan".
        away = status.distance_to_goal_m
        goal = f"{'none':>9}" if math.isnan(away) else f"{away:7.2f} m"
        print(
            f"{prefix}t={status.time_s:7.1f}s {status.where} goal {goal} {status.motion} "
            f"peak={status.peak_activation:+5.2f} {status.mode:<9} | "
            f"{status.state.value}, overruns {status.overruns}, p99 {status.period_p99_ms:.1f} "
            f"ms, dropped {status.dropped}{fault}",
            file=self.out,
            flush=True,
        )
