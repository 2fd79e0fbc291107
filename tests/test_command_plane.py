"""The command plane as an outside tester probes it: exact keys, the e-stop first and never
refused, bounded input, answers with results, roles enforced end to end.

The first tests run the service in this process (the desk and the loop, no network); the rest
run the daemon as its own process on loopback and talk to it with raw Zenoh sessions.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, ClassVar

import orjson
import pytest
import zenoh

from nfdrive.client import DaemonUnreachableError, Robot
from nfdrive.errors import DriverInitializationError, DriverOperationError
from nfdrive.interfaces import PlanarObservation
from nfdrive.io.messages import EventRecord, Lifecycle
from nfdrive.io.planar.schemas import Mode
from nfdrive.kinds.planar import PlanarGoals, Workspace
from nfdrive.runtime.clock import MonotonicClock, VirtualClock
from nfdrive.runtime.commands import CommandDesk
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service
from nfdrive.sim.driver import SimPlanarDriver

from .daemon_helpers import (
    DEFAULT_CONFIG,
    acl_config,
    client_config,
    daemon,
    free_port,
    raw_get,
    raw_session,
    router,
    wait_for,
    wait_ready,
    write_config,
)

GOAL = orjson.dumps({"x_m": 30.0, "y_m": 5.0})


# -- the desk, on the caller's side ----------------------------------------------------------
def desk_of_default_robot() -> CommandDesk:
    """The desk of the default robot (5 m/s, 50 Hz) with a 100 x 100 m workspace."""
    config = load_config(DEFAULT_CONFIG)
    desk = Service(config, VirtualClock()).desk
    goals = PlanarGoals(
        Workspace(0.0, 100.0, 0.0, 100.0),
        config.robot.max_linear_mps,
        config.service.period_ns / 1e9,
    )
    desk.take_goals(goals, None)
    return desk


def fill_queue(desk: CommandDesk) -> None:
    """Goals until the desk refuses one for load (nobody drains it here)."""
    for _ in range(10_000):
        ok, reply = desk.handle("cmd/goal", GOAL)
        if not ok:
            assert "too many commands waiting" in reply["error"]
            return
    raise AssertionError("the queue never filled")


def test_an_estop_latches_at_once_even_when_the_queue_is_full() -> None:
    desk = desk_of_default_robot()
    fill_queue(desk)
    ok, reply = desk.handle("cmd/estop", None)
    assert ok, reply
    # Latched now, on this thread, before any loop has run: a goal is already refused.
    ok, reply = desk.handle("cmd/goal", orjson.dumps({"x_m": 1.0, "y_m": 1.0}))
    assert not ok
    assert "e-stop is latched" in reply["error"]


def test_a_stop_is_never_refused_for_load_and_keeps_its_place() -> None:
    desk = desk_of_default_robot()
    fill_queue(desk)
    ok, reply = desk.handle("cmd/stop", b"ignored: cmd/stop takes no payload")
    assert ok, reply
    kinds = [command.kind.value for command in desk.drain()]
    assert kinds[-1] == "stop"  # after every goal queued before it
    assert set(kinds[:-1]) == {"goal"}


def test_goal_tolerance_is_bounded_by_one_tick_of_travel_and_the_workspace() -> None:
    desk = desk_of_default_robot()
    # 5 m/s for 20 ms is 0.1 m a tick: the goal disk must be at least that wide; no wider
    # than the 100 x 100 m workspace's diagonal.
    for tolerance in (1e300, 1e-300, 0.0, -1.0, 0.04, 142.0):
        ok, reply = desk.handle(
            "cmd/goal", orjson.dumps({"x_m": 1.0, "y_m": 1.0, "tolerance_m": tolerance})
        )
        assert not ok, tolerance
        assert "tolerance_m: expected a positive value in [0.05, 141.421] m" in reply["error"]
    for tolerance in (0.05, 3.0, 141.0):
        ok, reply = desk.handle(
            "cmd/goal", orjson.dumps({"x_m": 1.0, "y_m": 1.0, "tolerance_m": tolerance})
        )
        assert ok, reply
    assert isinstance(desk.goals, PlanarGoals)
    low, high = desk.goals.tolerance_bounds_m()
    assert low == pytest.approx(0.05)
    assert high == pytest.approx(100.0 * 2**0.5)


def test_an_error_reply_never_echoes_a_long_value() -> None:
    desk = desk_of_default_robot()
    long_text = "a" * 60_000
    for payload, names in (
        ({"x_m": long_text, "y_m": 1.0}, "x_m: expected a number"),
        ({long_text: 1.0, "x_m": 1.0, "y_m": 1.0}, "unknown key"),
    ):
        ok, reply = desk.handle("cmd/goal", orjson.dumps(payload))
        assert not ok
        assert names in reply["error"]
        assert len(orjson.dumps(reply)) < 400, reply
    ok, reply = desk.handle("params", orjson.dumps({"set": {long_text: 1.0}}))
    assert not ok
    assert "not a tunable parameter" in reply["error"]
    assert len(orjson.dumps(reply)) < 400


# -- the loop applying commands --------------------------------------------------------------
class ScriptedDriver(SimPlanarDriver):
    """The sim driver with test hooks: hold the loop in a read (to line commands up for one
    tick), fault once, and fail the next restarts (a fresh instance configured again)."""

    holding = threading.Event()
    held = threading.Event()
    release = threading.Event()
    fault_now = threading.Event()
    restart_failures: ClassVar[int] = 0
    instances: ClassVar[int] = 0

    def _configure(self) -> None:
        cls = type(self)
        cls.instances += 1
        if cls.instances > 1 and cls.restart_failures > 0:
            cls.restart_failures -= 1
            raise DriverInitializationError("drive 2: bus still down")
        super()._configure()

    def _read(self, now_ns: int) -> PlanarObservation:
        cls = type(self)
        if cls.fault_now.is_set():
            cls.fault_now.clear()
            raise DriverOperationError("drive 2: heartbeat lost")
        if cls.holding.is_set():
            cls.holding.clear()
            cls.held.set()
            assert cls.release.wait(10.0), "the test never released the loop"
        return super()._read(now_ns)


@contextmanager
def running_service(listen: str | None = None) -> Iterator[tuple[Service, list[EventRecord]]]:
    """The default robot on the real-time clock in a thread, with the scripted driver; on
    Zenoh, listening on ``listen``, if given."""

    class Driver(ScriptedDriver):
        holding = threading.Event()
        held = threading.Event()
        release = threading.Event()
        fault_now = threading.Event()

    config = load_config(DEFAULT_CONFIG)
    if listen is not None:
        config = dataclasses.replace(
            config, zenoh=dataclasses.replace(config.zenoh, listen=(listen,))
        )
    events: list[EventRecord] = []
    service = Service(
        config,
        MonotonicClock(),
        driver=Driver(config.driver_options, config.robot),
        on_event=events.append,
        zenoh=listen is not None,
    )
    runner = threading.Thread(target=lambda: service.run(60.0))
    runner.start()
    try:
        wait_for(lambda: service.state is Lifecycle.ACTIVE, 10.0, "the loop")
        yield service, events
    finally:
        Driver.release.set()
        service.request_stop()
        runner.join(timeout=20.0)
        assert not runner.is_alive()


def driver_class(service: Service) -> type[ScriptedDriver]:
    cls = type(service.driver)
    assert issubclass(cls, ScriptedDriver)
    return cls


def mode(service: Service) -> Mode | None:
    last = service.last
    return None if last is None else last.mode


def test_reset_answers_with_the_restart_result_and_resume_while_faulted_is_refused() -> None:
    with running_service() as (service, events):
        cls = driver_class(service)
        wait_for(lambda: mode(service) is Mode.MOVING, 10.0, "the robot to move")
        cls.fault_now.set()
        wait_for(lambda: service.state is Lifecycle.FAULT, 5.0, "the fault")
        ok, reply = service.desk.handle("cmd/resume", None)
        assert not ok
        assert (
            "faulted (driver sim: drive 2: heartbeat lost): send cmd/reset first"
            in (reply["error"])
        )
        assert not [e for e in events if e.kind == "resume"]  # never logged as moving again
        cls.restart_failures = 1
        ok, reply = service.desk.handle("cmd/reset", None)
        assert not ok  # answered once the restart was tried: it failed, and says why
        assert "restart failed: drive 2: bus still down" in reply["error"]
        assert service.state is Lifecycle.FAULT
        ok, reply = service.desk.handle("cmd/reset", None)
        assert ok, reply
        assert reply["lifecycle"] == "active"
        wait_for(lambda: mode(service) is Mode.STOPPED, 5.0, "stopped after the reset")
        ok, reply = service.desk.handle("cmd/resume", None)
        assert ok, reply
        wait_for(lambda: mode(service) is Mode.MOVING, 5.0, "motion after resume")


def test_the_estop_is_applied_before_anything_queued_and_outranks_an_earlier_reset() -> None:
    with running_service() as (service, events):
        cls = driver_class(service)
        wait_for(lambda: mode(service) is Mode.MOVING, 10.0, "the robot to move")
        cls.holding.set()
        assert cls.held.wait(5.0)  # the loop waits in a read: what comes now meets one tick
        ok, reply = service.desk.handle("cmd/goal", GOAL)
        assert ok, reply
        resets: list[tuple[bool, dict[str, Any]]] = []
        sender = threading.Thread(
            target=lambda: resets.append(service.desk.handle("cmd/reset", None))
        )
        sender.start()
        wait_for(lambda: len(service.desk._queue) == 2, 5.0, "the reset to be queued")
        ok, reply = service.desk.handle("cmd/estop", None)
        assert ok, reply
        cls.release.set()
        sender.join(timeout=10.0)
        [(ok, reply)] = resets
        assert not ok, reply
        assert "an e-stop latched after this reset" in reply["error"]
        wait_for(lambda: mode(service) is Mode.ESTOP, 5.0, "the e-stop")
        kinds = [e.kind for e in events if e.kind in ("estop", "goal")]
        assert kinds == ["estop", "goal"]
        time.sleep(0.2)
        assert mode(service) is Mode.ESTOP
        assert service.desk.estop_latched


def test_an_answer_the_loop_gives_too_late_is_no_answer_and_the_command_still_applies() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with running_service(endpoint) as (service, _):
        cls = driver_class(service)
        robot = Robot("r1", connect=[endpoint])
        try:
            wait_ready(robot)
            robot.estop()
            cls.holding.set()
            assert cls.held.wait(5.0)  # the loop is held: the reset waits for it
            with pytest.raises(DaemonUnreachableError, match=r"no answer within 0\.5 s"):
                robot.reset(timeout_s=0.5)  # Zenoh's own "Timeout" is not the daemon's error
            cls.release.set()
            wait_for(lambda: not service.desk.estop_latched, 5.0, "the reset to apply")
            assert robot.reset()["ok"] is True  # a second reset: nothing latched, answered ok
        finally:
            robot.close()


# -- the daemon on loopback, probed with raw sessions ----------------------------------------
@pytest.fixture
def open_daemon(tmp_path: Path) -> Iterator[str]:
    """A daemon of r1 without access control; yields its endpoint once it answers."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with daemon(tmp_path, write_config(tmp_path, "r1.toml"), "--listen", endpoint):
        robot = Robot("r1", connect=[endpoint])
        try:
            wait_ready(robot)
        finally:
            robot.close()
        yield endpoint


def moving(robot: Robot) -> bool:
    state = robot.state()
    return bool(state["mode"] == "moving" and state["command"]["linear_mps"] > 0.5)


def test_a_wildcard_query_runs_no_command_and_names_the_exact_key(open_daemon: str) -> None:
    session = raw_session(open_daemon)
    robot = Robot("r1", session=session)
    try:
        wait_for(lambda: moving(robot), 10.0, "the robot to move")
        answers = raw_get(session, "nfdrive/**")
        assert answers  # every queryable it reaches answers, and none obeys
        assert not [a for a in answers if a.ok], answers
        for a in answers:
            assert "a command runs only on its exact key (send nfdrive/r1/" in a.error
        time.sleep(0.3)
        assert moving(robot)  # neither stopped nor e-stopped
        robot.estop()
        wait_for(lambda: robot.state()["mode"] == "estop", 3.0, "the e-stop")
        answers = raw_get(session, "nfdrive/r1/cmd/re$*")
        errors = sorted(a.error.rsplit("(send ", 1)[-1] for a in answers)
        assert errors == ["nfdrive/r1/cmd/reset)", "nfdrive/r1/cmd/resume)"]
        time.sleep(0.3)
        status = robot.status()
        assert status["mode"] == "estop"
        assert status["estop_latched"] is True
    finally:
        robot.close()
        session.close()  # type: ignore[no-untyped-call]


def test_payloads_are_bounded_before_parsing_and_ignored_where_none_is_expected(
    open_daemon: str,
) -> None:
    session = raw_session(open_daemon)
    robot = Robot("r1", session=session)
    try:
        over = b'{"x_m": 1, "y_m": 1, "pad": "' + b"a" * 100_000 + b'"}'
        [answer] = raw_get(session, "nfdrive/r1/cmd/goal", over)
        assert not answer.ok
        assert "payload of 100031 bytes is over the limit of 65536 bytes" in answer.error
        assert answer.size_bytes < 400
        # Zenoh drops a message over 16 times the limit while reassembling it: no answer,
        # and the link stays up.
        assert raw_get(session, "nfdrive/r1/cmd/goal", b"a" * (2 << 20), timeout_s=3.0) == []
        [answer] = raw_get(session, "nfdrive/r1/status", b"not json" * 10_000)
        assert answer.ok  # status takes no payload: never read, never parsed
        assert answer.body is not None
        assert answer.body["status"]["lifecycle"] == "active"
        robot.stop()
        wait_for(lambda: robot.state()["mode"] == "stopped", 3.0, "the stop")
        [answer] = raw_get(session, "nfdrive/r1/cmd/estop", b"{broken")
        assert answer.ok  # an e-stop is never refused, whatever came with it
        wait_for(lambda: robot.state()["mode"] == "estop", 3.0, "the e-stop")
    finally:
        robot.close()
        session.close()  # type: ignore[no-untyped-call]


def listening_session(endpoint: str) -> zenoh.Session:
    """A peer session listening on ``endpoint`` (loopback), connecting nowhere."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", orjson.dumps([endpoint]).decode())
    return zenoh.open(config)


class Impostor:
    """A session that answers ``status`` and publishes ``state`` for r1 as if it were the
    daemon, and holds tokens where the daemon's would be."""

    FAKE: ClassVar[dict[str, object]] = {"fake": True, "mode": "fake", "lifecycle": "fake"}

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        fake = orjson.dumps({"ok": True, "status": self.FAKE})
        self.queryable = self.session.declare_queryable(
            "nfdrive/r1/status", lambda query: query.reply(query.key_expr, fake)
        )
        self.tokens = [
            self.session.liveliness().declare_token(key)
            for key in ("nfdrive/r1/alive", "nfdrive/r1/alive/0123456789abcdef")
        ]
        self._stop = threading.Event()
        self._publisher = threading.Thread(target=self._publish)
        self._publisher.start()

    def _publish(self) -> None:
        data = orjson.dumps(self.FAKE)
        while not self._stop.wait(0.02):
            self.session.put("nfdrive/r1/state", data)

    def close(self) -> None:
        self._stop.set()
        self._publisher.join()
        self.session.close()  # type: ignore[no-untyped-call]


def watch_states(robot: Robot, seconds: float) -> list[dict[str, Any]]:
    """Every ``state`` the client accepts for ``seconds``."""
    seen: list[dict[str, Any]] = []
    subscriber = robot.subscribe("state", seen.append)
    time.sleep(seconds)
    subscriber.undeclare()  # type: ignore[no-untyped-call]
    return seen


def test_the_client_takes_replies_and_state_only_from_the_daemon(tmp_path: Path) -> None:
    # A router without access control forwards whatever anyone sends, to everyone.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        router(tmp_path, endpoint, acl=False),
        daemon(tmp_path, client_config(tmp_path, "r1", endpoint, acl=False)),
    ):
        robot = Robot("r1", connect=[endpoint])
        impostor: Impostor | None = None
        try:
            wait_ready(robot)
            impostor = Impostor(raw_session(endpoint, mode="client"))
            time.sleep(0.5)
            for _ in range(5):
                assert robot.status()["lifecycle"] == "active"
                assert robot.state()["lifecycle"] == "active"
            seen = watch_states(robot, 1.0)
            assert seen
            assert all(s["lifecycle"] == "active" for s in seen)
            assert robot.dropped > 0  # the impostor's answers and samples did arrive
        finally:
            if impostor is not None:
                impostor.close()
            robot.close()


@contextmanager
def access_controlled(tmp_path: Path, where: str) -> Iterator[str]:
    """r1 with access control on, enforced by ``where``: the router of a fleet (r1 a client
    behind it), or the daemon itself in router mode. Yields the endpoint to connect to."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    if where == "router":
        with (
            router(tmp_path, endpoint, acl=True),
            daemon(tmp_path, client_config(tmp_path, "r1", endpoint, acl=True)),
        ):
            yield endpoint
    else:
        config = acl_config(tmp_path, endpoint)
        config.write_text(config.read_text().replace("[zenoh]", '[zenoh]\nmode = "router"'))
        with daemon(tmp_path, config):
            yield endpoint


@pytest.mark.parametrize("where", ["router", "daemon"])
def test_a_viewer_cannot_publish_answer_or_hold_a_token_for_the_daemon(
    tmp_path: Path, where: str
) -> None:
    with access_controlled(tmp_path, where) as endpoint:
        operator = raw_session(endpoint, "operator")
        robot = Robot("r1", session=operator)
        impostor: Impostor | None = None
        try:
            wait_ready(robot)
            impostor = Impostor(raw_session(endpoint, "viewer", mode="client"))
            time.sleep(0.5)
            # What the operator's own session receives, before any check of the client's:
            received: list[bytes] = []
            subscriber = operator.declare_subscriber(
                "nfdrive/r1/state", lambda sample: received.append(sample.payload.to_bytes())
            )
            time.sleep(1.0)
            subscriber.undeclare()  # type: ignore[no-untyped-call]
            assert received
            assert not [r for r in received if b"fake" in r]
            answers = raw_get(operator, "nfdrive/r1/status")
            assert [a.body["status"]["lifecycle"] for a in answers if a.body] == ["active"]
            tokens = [
                str(r.ok.key_expr) for r in operator.liveliness().get("nfdrive/r1/**") if r.ok
            ]
            assert tokens == [f"nfdrive/r1/alive/{answers[0].replier}"]
            assert robot.dropped == 0  # nothing reached the client to drop
        finally:
            if impostor is not None:
                impostor.close()
            robot.close()
            operator.close()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("where", ["router", "daemon"])
def test_the_acl_lets_no_wildcard_query_reach_a_command(tmp_path: Path, where: str) -> None:
    with access_controlled(tmp_path, where) as endpoint:
        operator = raw_session(endpoint, "operator")
        robot = Robot("r1", session=operator)
        try:
            wait_ready(robot)
            wait_for(lambda: moving(robot), 10.0, "the robot to move")
            for key in (
                "nfdrive/r1/cmd/*",
                "nfdrive/r1/cmd/re$*",
                "nfdrive/**",
                "nfdrive/*/status",
            ):
                assert raw_get(operator, key, timeout_s=1.0) == [], key  # denied: no answer
            [answer] = raw_get(operator, "nfdrive/r1/status")
            assert answer.ok
            assert moving(robot)
        finally:
            robot.close()
            operator.close()  # type: ignore[no-untyped-call]


def test_without_the_daemon_the_client_believes_no_impostor() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    impostor = Impostor(listening_session(endpoint))  # all there is at the endpoint
    robot = Robot("r1", connect=[endpoint], timeout_s=1.0)
    try:
        # It holds a token shaped like the daemon's, but its answers do not come from that id.
        wait_for(
            lambda: list(robot.session.liveliness().get("nfdrive/r1/alive/*", timeout=1.0)),
            5.0,
            "the impostor's token",
        )
        with pytest.raises(DaemonUnreachableError, match="no answer"):
            robot.status()
        with pytest.raises(DaemonUnreachableError, match="no state"):
            robot.state(timeout_s=1.0)
        assert robot.dropped > 0
    finally:
        robot.close()
        impostor.close()


DAEMON_TABLES = {
    'mode = "client"\nlisten = []\nconnect = ["tcp/127.0.0.1:7447"]\n'
    'credentials_file = "c.txt"\noperators = ["operator"]\n': (
        "zenoh.operators: expected no roles on a client daemon (its router enforces them)"
    ),
    'daemons = ["r1"]\n': "zenoh.daemons: only for nfdrive router",
    "max_payload_bytes = 10\n": (
        "zenoh.max_payload_bytes: expected a size in [1024, 16777216] bytes, got 10"
    ),
    'credentials_file = "c.txt"\nviewers = ["a b"]\n': "zenoh.viewers: expected names of",
}
ROUTER_TABLES = {
    '[zenoh]\nmode = "peer"\n': 'zenoh.mode: expected "router" (or nothing), got "peer"',
    '[zenoh]\ncredentials_file = "c.txt"\noperators = ["operator"]\n': (
        "zenoh.daemons: expected the users that are daemons when operators or viewers are set"
    ),
    '[service]\nrobot_id = "r1"\n': "service: unknown key (a router's config has [zenoh] only)",
}


@pytest.mark.parametrize(("table", "message"), DAEMON_TABLES.items())
def test_a_bad_zenoh_table_is_refused_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], table: str, message: str
) -> None:
    from nfdrive.cli import main

    config = write_config(tmp_path, "bad.toml", "[zenoh]\n" + table)
    assert main(["check", str(config)]) == 2
    assert f"{config}: {message}" in capsys.readouterr().err


@pytest.mark.parametrize(("text", "message"), ROUTER_TABLES.items())
def test_a_bad_router_config_is_refused_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    from nfdrive.cli import main

    config = tmp_path / "router.toml"
    config.write_text(text)
    assert main(["router", str(config), "--duration", "0.1"]) == 2
    assert f"{config}: {message}" in capsys.readouterr().err
