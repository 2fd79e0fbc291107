"""A small typed client for nfdrive daemons over Zenoh, and the fleet view of ``nfdrive monitor``.

::

    from nfdrive.client import Robot
    with Robot("r1", connect=["tcp/127.0.0.1:7447"]) as robot:
        robot.set_goal(20.0, 5.0)
        print(robot.state()["distance_to_goal_m"])

A refused command raises :class:`CommandRefusedError` with the daemon's reason; no answer
within the timeout raises :class:`DaemonUnreachableError`. Sessions connect to the given
endpoints (the daemon's or the router's) and nowhere else: multicast scouting off, and no
connection to a session that gossip tells of.

Only the daemon is listened to: the daemon holds the liveliness token
``nfdrive/<robot_id>/alive/<zid>`` (``zid`` its session id); a reply is taken only when Zenoh
says it comes from such a session (``Reply.replier_id``), a sample only when its source info
names one. With the daemon's or the router's access control on, nobody else may declare that
token, answer the daemon's queries or publish on its keys. Without access control any local
process can declare a token too, and source info is whatever the publisher wrote: those checks
then keep out honest mistakes, not an impostor.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import orjson
import zenoh

from nfdrive.closing import Closing
from nfdrive.errors import NfdriveError
from nfdrive.io.zenoh_access import ALIVE_PATTERN, robot_prefix

DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)


class CommandRefusedError(NfdriveError):
    """The daemon answered a command with an error."""


class DaemonUnreachableError(NfdriveError, TimeoutError):
    """No daemon answered in time."""


def open_session(
    connect: Sequence[str] = DEFAULT_CONNECT,
    *,
    user: str | None = None,
    password: str | None = None,
    tls_root_ca: str | None = None,
) -> zenoh.Session:
    """A Zenoh session that connects to the given endpoints, multicast scouting off.

    It is a peer that listens nowhere: unlike a Zenoh client it opens even when the daemon or
    router is not up yet, and keeps reconnecting in the background when it goes away.
    """
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("connect/exit_on_failure", "false")
    # Only the endpoints given: a session that gossip tells of could be anyone's.
    config.insert_json5("scouting/gossip/autoconnect", "[]")
    if tls_root_ca is not None:  # for tls/ endpoints: the CA that signed the daemon's certificate
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(tls_root_ca))
    if user is not None:
        config.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": user, "password": password or ""})
        )
    return zenoh.open(config)


class Robot(Closing):
    """One daemon, by robot id. A context manager; ``close()`` is idempotent."""

    def __init__(
        self,
        robot_id: str,
        *,
        connect: Sequence[str] = DEFAULT_CONNECT,
        user: str | None = None,
        password: str | None = None,
        session: zenoh.Session | None = None,
        timeout_s: float = 2.0,
        tls_root_ca: str | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.prefix = robot_prefix(robot_id)
        self.timeout_s = timeout_s
        #: Where this robot's session connects (for messages; None: a session given to us).
        self.endpoints: tuple[str, ...] | None = None if session is not None else tuple(connect)
        self._own_session = session is None
        self.session = (
            session
            if session is not None
            else open_session(connect, user=user, password=password, tls_root_ca=tls_root_ca)
        )
        self.daemons = DaemonTokens(self.session, f"{self.prefix}/alive/*")
        self._dropped = 0
        self._dropped_lock = threading.Lock()

    @property
    def dropped(self) -> int:
        """Replies and samples dropped: not from the daemon, or not JSON."""
        with self._dropped_lock:
            return self._dropped

    def _drop(self) -> None:
        with self._dropped_lock:
            self._dropped += 1

    # -- commands ------------------------------------------------------------------------------
    def set_goal(
        self, x_m: float, y_m: float, tolerance_m: float | None = None, *, z_m: float | None = None
    ) -> dict[str, Any]:
        """Send a new goal (an arm's with ``z_m``, base frame); returns the daemon's reply."""
        request: dict[str, float] = {"x_m": x_m, "y_m": y_m}
        if z_m is not None:
            request["z_m"] = z_m
        if tolerance_m is not None:
            request["tolerance_m"] = tolerance_m
        return self.query("cmd/goal", request)

    def stop(self) -> dict[str, Any]:
        """Ramp to zero and hold."""
        return self.query("cmd/stop")

    def resume(self) -> dict[str, Any]:
        """Move again after a stop or a reset (refused while latched or faulted)."""
        return self.query("cmd/resume")

    def estop(self) -> dict[str, Any]:
        """Emergency stop, latched until :meth:`reset`."""
        return self.query("cmd/estop")

    def reset(self, timeout_s: float = 30.0) -> dict[str, Any]:
        """Clear the e-stop latch and a fault; the robot stays stopped. The daemon answers once
        a faulted driver's restart has been tried (it can take seconds), with its result."""
        return self.query("cmd/reset", timeout_s=timeout_s)

    def status(self) -> dict[str, Any]:
        """The daemon's newest status."""
        status: dict[str, Any] = self.query("status")["status"]
        return status

    def params(self) -> dict[str, Any]:
        """Tunable parameters with their bounds."""
        return self.query("params")

    def set_params(self, **values: float) -> dict[str, Any]:
        """Set tunable parameters (applied between ticks)."""
        return self.query("params", {"set": values})

    def query(
        self,
        name: str,
        request: dict[str, Any] | bytes | None = None,
        *,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Send one query and return the daemon's ok reply; raise on its error reply or on
        silence. Replies from any other session are dropped."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        payload = (
            request
            if isinstance(request, bytes)
            else (None if request is None else orjson.dumps(request))
        )
        deadline = time.monotonic() + timeout
        self.wait_alive(timeout)
        # Every queryable on the key, every reply: Zenoh's default target and consolidation
        # could pick another session's queryable or drop the daemon's reply for another's.
        replies = self.session.get(
            f"{self.prefix}/{name}",
            payload=payload,
            timeout=max(deadline - time.monotonic(), 0.001),
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        for reply in replies:
            replier = reply.replier_id
            if replier is None or str(replier.zid) not in self.daemons.zids():
                self._drop()
                continue
            if reply.ok is not None:
                answer: dict[str, Any] = orjson.loads(reply.ok.payload.to_bytes())
                return answer
            error = _error_object(reply)
            if error is None:  # Zenoh's own "Timeout": the daemon got it, and did not answer
                break
            raise CommandRefusedError(f"{self.robot_id} {name}: {error.get('error', error)}")
        raise DaemonUnreachableError(
            f"{self.robot_id} {name}: no answer within {timeout:g} s "
            f"(the daemon at {self._where()})"
        )

    def wait_alive(self, timeout_s: float | None = None) -> None:
        """Wait until the daemon's liveliness token is seen; raise
        :class:`DaemonUnreachableError` ("no daemon answered at <endpoints>") on timeout."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        if not self.daemons.wait(timeout):
            raise DaemonUnreachableError(
                f"no daemon answered at {self._where()} (robot {self.robot_id}, "
                f"waited {timeout:g} s)"
            )

    def _where(self) -> str:
        return "the session's endpoints" if self.endpoints is None else ", ".join(self.endpoints)

    # -- telemetry -----------------------------------------------------------------------------
    def state(self, timeout_s: float | None = None) -> dict[str, Any]:
        """Wait for the next ``state`` message."""
        got: list[dict[str, Any]] = []
        ready = threading.Event()

        def on_state(state: dict[str, Any]) -> None:
            if not ready.is_set():
                got.append(state)
                ready.set()

        subscriber = self.subscribe("state", on_state)
        try:
            wait = self.timeout_s if timeout_s is None else timeout_s
            if not ready.wait(wait):
                raise DaemonUnreachableError(f"{self.robot_id}: no state within {wait} s")
        finally:
            subscriber.undeclare()  # type: ignore[no-untyped-call]
        return got[0]

    def subscribe(
        self, topic: str, callback: Callable[[dict[str, Any]], None]
    ) -> zenoh.Subscriber[None]:
        """Call ``callback`` with every decoded message of ``topic`` (``state``, ``field``,
        ``scan``, ``diagnostics``, ``event``) that comes from the daemon; undeclare the
        returned subscriber to stop."""

        def on_sample(sample: zenoh.Sample) -> None:
            if not self.daemons.sent(sample):
                self._drop()
                return
            try:
                message = orjson.loads(sample.payload.to_bytes())
            except orjson.JSONDecodeError:
                self._drop()
                return
            callback(message)

        return self.session.declare_subscriber(f"{self.prefix}/{topic}", on_sample)

    def close(self) -> None:
        """Close the session if this robot opened it."""
        self.daemons.close()
        if self._own_session:
            self._own_session = False
            self.session.close()  # type: ignore[no-untyped-call]


def _error_object(reply: zenoh.Reply) -> dict[str, Any] | None:
    """The daemon's error reply as a dict; None for one that is not a JSON object (Zenoh
    answers a query nobody replied to in time with the text ``Timeout``)."""
    if reply.err is None:
        return None
    try:
        error = orjson.loads(reply.err.payload.to_bytes())
    except orjson.JSONDecodeError:
        return None
    return error if isinstance(error, dict) else None


class DaemonTokens:
    """The daemons' liveliness tokens under a key expression (``nfdrive/<id>/alive/*`` or
    :data:`ALIVE_PATTERN`), by robot id: who is alive, and which session ids speak for them."""

    def __init__(
        self, session: zenoh.Session, key_expr: str, on_change: Callable[[str], None] | None = None
    ) -> None:
        self._changed = threading.Condition()
        self._zids: dict[str, set[str]] = {}
        self._on_change = on_change
        self._closed = False
        # A direct callback (on Zenoh's thread, it only updates a set): zenoh-python's default
        # runs a Python thread per callback, which keeps the interpreter from exiting while
        # the subscriber is declared.
        self._subscriber = session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.Callback(self._on_token, indirect=False), history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 4:
            return
        robot_id, zid = parts[1], parts[3]
        with self._changed:
            zids = self._zids.setdefault(robot_id, set())
            if sample.kind == zenoh.SampleKind.PUT:
                zids.add(zid)
            else:
                zids.discard(zid)
            self._changed.notify_all()
        if self._on_change is not None:
            self._on_change(robot_id)

    def zids(self, robot_id: str | None = None) -> set[str]:
        """The session ids holding a token (of one robot, or of the only one watched)."""
        with self._changed:
            if robot_id is not None:
                return set(self._zids.get(robot_id, ()))
            return set().union(*self._zids.values())

    def alive(self, robot_id: str) -> bool:
        """Whether some session holds the robot's token."""
        return bool(self.zids(robot_id))

    def wait(self, timeout_s: float) -> bool:
        """Wait until some token is held; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not any(self._zids.values()):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(left)
            return True

    def sent(self, sample: zenoh.Sample, robot_id: str | None = None) -> bool:
        """Whether a sample's source info names a session holding the token."""
        source = sample.source_info
        return source is not None and str(source.source_id.zid) in self.zids(robot_id)

    def close(self) -> None:
        """Stop watching (idempotent)."""
        if not self._closed:
            self._closed = True
            self._subscriber.undeclare()  # type: ignore[no-untyped-call]


@dataclass
class RobotView:
    """What the monitor knows of one robot."""

    robot_id: str
    alive: bool = True
    state: dict[str, Any] = field(default_factory=dict)
    last_seen_s: float = 0.0


class Fleet:
    """Every daemon reachable through a session: liveliness for who is there, ``state`` for
    what each is doing (only samples from the session holding its token). Thread-safe snapshot
    via :meth:`robots`."""

    def __init__(self, session: zenoh.Session, only: Sequence[str] = ()) -> None:
        self.session = session
        self.only = set(only)
        self._lock = threading.Lock()
        self._robots: dict[str, RobotView] = {}
        self._state_sub = session.declare_subscriber(
            "nfdrive/*/state", zenoh.handlers.Callback(self._on_state, indirect=False)
        )
        self.tokens = DaemonTokens(session, ALIVE_PATTERN, self._on_alive)

    def _robot_id(self, key: str) -> str | None:
        parts = key.split("/")
        if len(parts) < 3:
            return None
        robot_id = parts[1]
        return robot_id if not self.only or robot_id in self.only else None

    def _on_state(self, sample: zenoh.Sample) -> None:
        robot_id = self._robot_id(str(sample.key_expr))
        if robot_id is None or not self.tokens.sent(sample, robot_id):
            return
        try:
            state = orjson.loads(sample.payload.to_bytes())
        except orjson.JSONDecodeError:
            return  # not ours to judge; a monitor shows what it can read
        with self._lock:
            view = self._robots.setdefault(robot_id, RobotView(robot_id))
            view.state = state
            view.last_seen_s = time.monotonic()

    def _on_alive(self, robot_id: str) -> None:
        if self.only and robot_id not in self.only:
            return
        alive = self.tokens.alive(robot_id)
        with self._lock:
            view = self._robots.setdefault(robot_id, RobotView(robot_id))
            view.alive = alive

    def robots(self) -> list[RobotView]:
        """A copy of every robot seen, sorted by id."""
        with self._lock:
            return [
                RobotView(v.robot_id, v.alive, dict(v.state), v.last_seen_s)
                for _, v in sorted(self._robots.items())
            ]

    def close(self) -> None:
        """Stop watching."""
        self._state_sub.undeclare()  # type: ignore[no-untyped-call]
        self.tokens.close()


def format_fleet(robots: Sequence[RobotView]) -> str:
    """The monitor's table: one line per robot."""
    lines = [
        f"{'robot':<12} {'alive':<5} {'lifecycle':<10} {'mode':<10} {'x':>8} {'y':>8} "
        f"{'goal':>8} {'speed':>6} {'peak':>6} {'overruns':>8}  fault"
    ]
    for view in robots:
        s = view.state
        # A mobile base's pose, or an arm's flange (which has no speed command).
        pose = s.get("pose") or s.get("flange") or {}
        command = s.get("command", {})
        lines.append(
            f"{view.robot_id:<12} {'yes' if view.alive else 'GONE':<5} "
            f"{s.get('lifecycle', '-'):<10} {s.get('mode', '-'):<10} "
            f"{_num(pose.get('x_m')):>8} {_num(pose.get('y_m')):>8} "
            f"{_num(s.get('distance_to_goal_m')):>8} {_num(command.get('linear_mps')):>6} "
            f"{_num(s.get('peak_activation')):>6} {s.get('overruns', '-')!s:>8}  "
            f"{s.get('fault') or ''}"
        )
    return "\n".join(lines)


def _num(value: object) -> str:
    return f"{value:.2f}" if isinstance(value, int | float) else "-"
