"""Operator commands: validated where they arrive, applied by the loop between ticks.

Commands come in on another thread (Zenoh's); :meth:`CommandDesk.submit` checks each one
completely, and only a valid command is queued. The loop drains the queue before each tick, so a
command never changes anything in the middle of one. A malformed command changes nothing.

=============  ===========================================  =====================================
name           payload                                      effect
=============  ===========================================  =====================================
``cmd/goal``   the kind's goal: ``{"x_m": X, "y_m": Y,     new goal (tolerance optional); the
               "tolerance_m": T}``, an arm's with ``z_m``   field re-settles; resumes motion;
                                                            refused while the e-stop is latched
``cmd/stop``   none                                         ramp to zero and hold (mode stopped)
``cmd/resume`` none                                         move again after ``cmd/stop``/reset;
                                                            answered once the loop applied it:
                                                            refused while latched or faulted
``cmd/estop``  none                                         zero at once, latched (mode estop)
``cmd/reset``  none                                         clear the e-stop latch and a fault
                                                            (restarting a faulted driver); the
                                                            robot stays stopped until resume;
                                                            answered with the restart's result
``status``     none                                         the newest state, lifecycle, health
``params``     none, or ``{"set": {NAME: VALUE, ...}}``     get, or set within the kind's bounds
=============  ===========================================  =====================================

The e-stop never waits in the queue: it latches here, on the caller's thread, at once, and can
never be refused for load; the loop reads the latch at the start of its next tick, before
anything queued. ``cmd/stop`` is never refused for load either (it holds one slot of its own).
A payload where none is expected is ignored. What a goal is, and which controller parameters
may be set within which bounds, is the robot kind's (:mod:`nfdrive.runtime.kind`).
"""

from __future__ import annotations

import bisect
import dataclasses
import enum
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

from nfdrive.io.messages import Message
from nfdrive.io.zenoh_link import Responder, clipped, error_message, parse_json_object, shown
from nfdrive.runtime.kind import GoalParser, Tunable


class CommandKind(enum.Enum):
    """What a queued command does."""

    GOAL = "goal"
    STOP = "stop"
    RESUME = "resume"
    RESET = "reset"
    SET_PARAMS = "set_params"


@dataclass(frozen=True, slots=True)
class Command:
    """A validated command waiting for the loop."""

    kind: CommandKind
    #: Order of arrival.
    seq: int
    #: The kind's goal (for a goal command).
    goal: Any = None
    params: tuple[tuple[str, float], ...] = ()
    #: The answer, for a command answered once the loop has applied it (resume, reset).
    reply: Responder | None = None
    #: For a reset: how many e-stops had been latched when it came (a later one outranks it).
    estops: int = 0


#: Commands the queue holds; past this a goal, params, resume or reset is refused for load.
QUEUE_SIZE = 256
#: How long :meth:`CommandDesk.handle` waits for an answer the loop gives.
HANDLE_TIMEOUT_S = 30.0


class CommandError(ValueError):
    """A command that is refused; the message says why."""


class CommandDesk:
    """Validates commands on the caller's thread and queues them for the loop.

    ``tunables``: the controller parameters ``params`` may set, with their bounds; ``params``
    the controller's parameters now. Goals are refused until the loop hands the desk its
    kind's goal parser (:meth:`take_goals`, once the driver's world is known).
    """

    def __init__(self, tunables: dict[str, Tunable], params: Any) -> None:
        self.tunables = tunables
        self.goals: GoalParser | None = None
        self._lock = threading.Lock()
        self._queue: deque[Command] = deque()
        self._stop: Command | None = None
        self._seq = 0
        self._status: Message = {"lifecycle": "unconfigured"}
        self._params = params
        self._goal: Any = None
        self._estops = 0
        self._estop_latched = False
        self._closed = False

    # -- loop side -----------------------------------------------------------------------------
    @property
    def estop_latched(self) -> bool:
        """Whether an e-stop is latched (set by ``cmd/estop`` at once, cleared by a reset)."""
        with self._lock:
            return self._estop_latched

    @property
    def estops(self) -> int:
        """How many e-stops have latched so far."""
        with self._lock:
            return self._estops

    def release_estop(self, estops: int) -> bool:
        """Clear the latch for a reset that came after ``estops`` e-stops; False (and still
        latched) if another e-stop has latched since."""
        with self._lock:
            if self._estops != estops:
                return False
            self._estop_latched = False
            return True

    def drain(self) -> list[Command]:
        """Every queued command, in order of arrival (the newest stop among them)."""
        with self._lock:
            commands = list(self._queue)
            self._queue.clear()
            stop, self._stop = self._stop, None
        if stop is not None:
            bisect.insort(commands, stop, key=lambda c: c.seq)
        return commands

    def take_goals(self, goals: GoalParser, goal: Any) -> None:
        """Accept goals from now on, parsed by ``goals``; ``goal`` is the one the loop aims at."""
        with self._lock:
            self.goals = goals
            self._goal = goal

    def update(self, status: Message, params: Any, goal: Any) -> None:
        """The loop's newest status, parameters and goal, for ``status``, ``params`` and the
        defaults of ``cmd/goal``."""
        with self._lock:
            self._status = status
            self._params = params
            self._goal = goal

    def close(self) -> None:
        """Refuse what is still queued (the loop has ended) and everything from now on."""
        with self._lock:
            self._closed = True
            waiting = list(self._queue)
            self._queue.clear()
        for command in waiting:
            if command.reply is not None:
                command.reply(False, error_message(command.kind.value, "the daemon stopped"))

    # -- caller side ---------------------------------------------------------------------------
    def submit(self, name: str, payload: bytes | None, respond: Responder) -> None:
        """Take one query; ``respond`` is called once: at once, or by the loop for a command
        answered with its result (resume, reset)."""
        try:
            reply = self._dispatch(name, payload, respond)
        except (CommandError, ValueError) as exc:
            respond(False, error_message(name, str(exc)))
            return
        if reply is not None:
            respond(True, {"ok": True, "command": name, **reply})

    def handle(
        self, name: str, payload: bytes | None, timeout_s: float = HANDLE_TIMEOUT_S
    ) -> tuple[bool, Message]:
        """:meth:`submit` for a caller that waits for the answer (never the loop itself)."""
        answered = threading.Event()
        answer: list[tuple[bool, Message]] = []

        def respond(ok: bool, message: Message) -> None:
            answer.append((ok, message))
            answered.set()

        self.submit(name, payload, respond)
        if not answered.wait(timeout_s):
            return False, error_message(name, f"no answer from the loop within {timeout_s} s")
        return answer[0]

    def _dispatch(self, name: str, payload: bytes | None, respond: Responder) -> Message | None:
        if name == "cmd/estop":
            with self._lock:  # nothing else: an e-stop is never refused, never waits
                self._estops += 1
                self._estop_latched = True
            return {}
        if name == "cmd/stop":
            with self._lock:
                self._seq += 1
                self._stop = Command(CommandKind.STOP, self._seq)
            return {}
        if name == "status":
            with self._lock:
                return {"status": self._status}
        if name == "cmd/goal":
            request = parse_json_object(payload)
            with self._lock:
                goals, current = self.goals, self._goal
            if goals is None:
                raise CommandError("no goals before the robot is configured; try again")
            goal, echo = goals.parse(request, current)
            with self._lock:
                if self._estop_latched:
                    raise CommandError("e-stop is latched: no goal until cmd/reset")
                self._put(CommandKind.GOAL, goal=goal)
            return {"goal": echo}
        if name == "params":
            return self._params_query(parse_json_object(payload))
        if name == "cmd/resume":
            with self._lock:
                if self._estop_latched:
                    raise CommandError("e-stop is latched: send cmd/reset first")
                self._put(CommandKind.RESUME, reply=respond)
            return None
        if name == "cmd/reset":
            with self._lock:
                self._put(CommandKind.RESET, reply=respond, estops=self._estops)
            return None
        raise CommandError(f"unknown command {shown(name)}")

    def _params_query(self, request: dict[str, Any]) -> Message:
        unknown = sorted(set(request) - {"set"})
        if unknown:
            raise CommandError(f"{clipped(unknown[0])}: unknown key (expected nothing, or 'set')")
        if "set" in request:
            changes = request["set"]
            if not isinstance(changes, dict) or not changes:
                raise CommandError("set: expected an object of parameter names and values")
            checked = tuple((key, self._tunable(key, changes)) for key in sorted(changes))
            with self._lock:
                params = self._params
            try:  # the dataclass's own checks too, before anything is queued
                dataclasses.replace(params, **dict(checked))
            except ValueError as exc:
                raise CommandError(str(exc)) from None
            with self._lock:
                self._put(CommandKind.SET_PARAMS, params=checked)
            return {"set": dict(checked)}
        with self._lock:
            params = self._params
        return {
            "params": {key: getattr(params, key) for key in self.tunables},
            "bounds": {
                key: {"low": lo, "low_included": inc, "high": hi}
                for key, (lo, inc, hi) in self.tunables.items()
            },
        }

    def _tunable(self, key: str, changes: dict[str, Any]) -> float:
        if key not in self.tunables:
            raise CommandError(
                f"set.{clipped(key)}: not a tunable parameter (one of {', '.join(self.tunables)})"
            )
        value = number(changes, key, f"set.{key}")
        lo, included, hi = self.tunables[key]
        if not ((value >= lo if included else value > lo) and value <= hi):
            bracket = "[" if included else "("
            raise CommandError(f"set.{key}: expected a value in {bracket}{lo}, {hi}], got {value}")
        return value

    def _put(self, kind: CommandKind, **fields: Any) -> None:
        """Queue a command (the lock held)."""
        if self._closed:
            raise CommandError("the daemon stopped")
        if len(self._queue) >= QUEUE_SIZE:
            raise CommandError("too many commands waiting; try again")
        self._seq += 1
        self._queue.append(Command(kind, self._seq, **fields))


def number(table: dict[str, Any], key: str, label: str | None = None) -> float:
    """``table[key]`` as a finite number, or CommandError naming ``label`` (default ``key``)."""
    value = table[key]
    name = label or key
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CommandError(f"{name}: expected a number, got {type(value).__name__} {shown(value)}")
    if not math.isfinite(value):
        raise CommandError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def goal_request(
    request: dict[str, Any], keys: tuple[str, ...], bounds_m: tuple[float, float]
) -> tuple[list[float], float | None]:
    """The coordinates ``keys`` of a ``cmd/goal`` request (each required) and its optional
    ``tolerance_m`` within ``bounds_m``; CommandError naming the key that is wrong."""
    allowed = (*keys, "tolerance_m")
    unknown = sorted(set(request) - set(allowed))
    if unknown:
        raise CommandError(f"{unknown[0][:48]}: unknown key (expected {', '.join(allowed)})")
    for key in keys:
        if key not in request:
            raise CommandError(f"{key}: missing key")
    coordinates = [number(request, key) for key in keys]
    tolerance = number(request, "tolerance_m") if "tolerance_m" in request else None
    low, high = bounds_m
    if tolerance is not None and not low <= tolerance <= high:
        raise CommandError(
            f"tolerance_m: expected a positive value in [{low:g}, {high:g}] m, got {tolerance!r}"
        )
    return coordinates, tolerance
