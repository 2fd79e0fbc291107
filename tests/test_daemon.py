"""The daemon over Zenoh, in separate processes on loopback: commands, safety, access control."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from nfdrive.client import CommandRefusedError, DaemonUnreachableError, Robot

from .daemon_helpers import (
    acl_config,
    daemon,
    free_port,
    make_certificates,
    wait_for,
    wait_ready,
    write_config,
)


@pytest.fixture
def running(tmp_path: Path):  # type: ignore[no-untyped-def]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = tmp_path / "daemon.mcap"
    config = write_config(tmp_path, "r1.toml")
    with daemon(tmp_path, config, "--listen", endpoint, "--log", str(log)) as process:
        robot = Robot("r1", connect=[endpoint])
        try:
            wait_ready(robot)
            yield process, robot, log
        finally:
            robot.close()


def test_client_sets_a_goal_and_watches_the_robot_arrive(running) -> None:  # type: ignore[no-untyped-def]
    _, robot, _ = running
    reply = robot.set_goal(20.0, 5.0, 1.0)
    assert reply["ok"] is True
    wait_for(lambda: robot.state()["mode"] == "reached", 30.0, "the robot to reach the goal")
    state = robot.state()
    assert state["goal"] == {"x_m": 20.0, "y_m": 5.0, "tolerance_m": 1.0}
    assert state["distance_to_goal_m"] <= 1.0 + 0.5  # it may coast a little past the edge
    assert state["lifecycle"] == "active"


BAD_GOALS = {
    b"not json": "not JSON",
    b'{"x_m": "a", "y_m": 1}': "x_m: expected a number",
    b'{"x_m": NaN, "y_m": 1}': "not JSON",
    b'{"x_m": 1e999, "y_m": 1}': "number is infinity",
    b'{"x_m": 1, "y_m": 1, "speed": 2}': "speed: unknown key",
    b'{"x_m": 1}': "y_m: missing key",
    b'{"x_m": 100000, "y_m": 1}': "outside the workspace",
    b'{"x_m": 1, "y_m": 1, "tolerance_m": -1}': "tolerance_m: expected a positive",
    b"[1, 2]": "must be a JSON object",
}


def test_malformed_commands_get_an_error_naming_the_problem_and_change_nothing(running) -> None:  # type: ignore[no-untyped-def]
    _, robot, _ = running
    before = robot.status()["goal"]
    for payload, expected in BAD_GOALS.items():
        with pytest.raises(CommandRefusedError, match=expected):
            robot.query("cmd/goal", payload)
    with pytest.raises(CommandRefusedError, match="unknown key"):
        robot.query("params", {"now": True})
    with pytest.raises(CommandRefusedError, match=r"set\.tau_s: not a tunable"):
        robot.set_params(tau_s=1.0)
    with pytest.raises(CommandRefusedError, match=r"set\.cruise_speed_mps: expected a value"):
        robot.set_params(cruise_speed_mps=1000.0)
    time.sleep(0.3)
    status = robot.status()
    assert status["goal"] == before
    assert status["mode"] == "moving"
    assert robot.params()["params"]["cruise_speed_mps"] == 5.0


def test_estop_latches_until_reset_and_resume(running) -> None:  # type: ignore[no-untyped-def]
    _, robot, _ = running
    wait_for(lambda: robot.state()["command"]["linear_mps"] > 1.0, 10.0, "the robot to move")
    robot.estop()
    wait_for(lambda: robot.state()["mode"] == "estop", 2.0, "the e-stop")
    assert robot.state()["command"] == {"linear_mps": 0.0, "angular_radps": 0.0}
    with pytest.raises(CommandRefusedError, match="e-stop is latched"):
        robot.resume()
    with pytest.raises(CommandRefusedError, match="e-stop is latched"):
        robot.set_goal(30.0, 0.0)  # a goal is refused and does not lift the latch
    time.sleep(0.3)
    assert robot.state()["mode"] == "estop"
    robot.reset()
    wait_for(lambda: robot.state()["mode"] == "stopped", 2.0, "stopped after the reset")
    robot.resume()
    wait_for(lambda: robot.state()["command"]["linear_mps"] > 0.5, 5.0, "motion after resume")


def test_stop_ramps_down_and_params_apply_between_ticks(running) -> None:  # type: ignore[no-untyped-def]
    _, robot, _ = running
    wait_for(lambda: robot.state()["command"]["linear_mps"] > 2.0, 10.0, "the robot to move")
    robot.set_params(cruise_speed_mps=1.0)
    # It slows down within the deceleration limit and stays at the new cruise speed.
    wait_for(lambda: robot.state()["command"]["linear_mps"] <= 1.0, 5.0, "the new speed")
    for _ in range(5):
        assert 0.5 < robot.state()["command"]["linear_mps"] <= 1.0 + 1e-9
    robot.stop()
    wait_for(lambda: robot.state()["command"]["linear_mps"] == 0.0, 3.0, "the stop")
    assert robot.state()["mode"] == "stopped"


def test_sigterm_stops_cleanly_with_a_valid_log(running) -> None:  # type: ignore[no-untyped-def]
    process, robot, log = running
    wait_for(lambda: robot.state()["command"]["linear_mps"] > 1.0, 10.0, "the robot to move")
    # Four messages a tick (pose, scan, state, field): 30 ticks are well over the 100 below.
    wait_for(lambda: robot.state()["tick"] >= 30, 10.0, "30 ticks logged")
    started = time.monotonic()
    process.signal(signal.SIGTERM)
    assert process.wait(10.0) == 0
    took = time.monotonic() - started
    print(f"SIGTERM to exit: {took:.2f} s")
    with log.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert summary.statistics.message_count > 100
    assert "SIGTERM" in process.output()


def test_liveliness_token_vanishes_with_the_daemon(tmp_path: Path) -> None:
    from nfdrive.client import Fleet, open_session

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with daemon(tmp_path, write_config(tmp_path, "a.toml"), "--listen", endpoint) as process:
        session = open_session([endpoint])
        fleet = Fleet(session)
        try:
            wait_for(lambda: [v.robot_id for v in fleet.robots() if v.alive] == ["r1"], 20.0, "r1")
            process.signal(signal.SIGKILL)
            wait_for(lambda: not fleet.robots()[0].alive, 15.0, "r1 to vanish")
        finally:
            fleet.close()
            session.close()  # type: ignore[no-untyped-call]


def test_only_the_operator_may_move_the_robot(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with daemon(tmp_path, acl_config(tmp_path, endpoint)):
        operator = Robot("r1", connect=[endpoint], user="operator", password="op-secret")
        viewer = Robot(
            "r1", connect=[endpoint], user="viewer", password="view-secret", timeout_s=1.0
        )
        stranger = Robot("r1", connect=[endpoint], timeout_s=1.0)
        impostor = Robot("r1", connect=[endpoint], user="operator", password="guess", timeout_s=1.0)
        try:
            wait_ready(operator)
            goal = operator.status()["goal"]
            assert viewer.state()["lifecycle"] == "active"  # a viewer may watch
            assert viewer.status()["goal"] == goal  # and ask for status
            for session in (viewer, stranger, impostor):
                with pytest.raises(DaemonUnreachableError):
                    session.set_goal(10.0, 10.0)
                with pytest.raises(DaemonUnreachableError):
                    session.estop()
            for session in (stranger, impostor):
                with pytest.raises(DaemonUnreachableError):
                    session.state(timeout_s=1.0)
            time.sleep(0.3)
            status = operator.status()
            assert status["goal"] == goal
            assert status["mode"] == "moving"
            operator.set_goal(10.0, 10.0)
            wait_for(lambda: operator.status()["goal"]["x_m"] == 10.0, 3.0, "the operator's goal")
        finally:
            for robot in (operator, viewer, stranger, impostor):
                robot.close()


def test_systemd_notify_ready_watchdog_and_stopping(tmp_path: Path) -> None:
    import os
    import socket

    address = str(tmp_path / "notify.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(address)
    listener.settimeout(20.0)
    config = write_config(tmp_path, "sd.toml")
    env = {"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "200000"}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        with daemon(tmp_path, config, "--no-zenoh") as process:
            messages: list[str] = []
            while messages.count("WATCHDOG=1") < 3:
                messages.append(listener.recv(256).decode())
            assert messages[0] == "READY=1"
            process.signal(signal.SIGTERM)
            assert process.wait(10.0) == 0
            while "STOPPING=1" not in messages:
                messages.append(listener.recv(256).decode())
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        listener.close()


TLS = """
[zenoh]
listen = ["{endpoint}"]
tls_certificate = "{cert}"
tls_private_key = "{key}"
"""


def test_tls_endpoint_needs_the_ca(tmp_path: Path) -> None:
    ca, cert, key = make_certificates(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = write_config(tmp_path, "tls.toml", TLS.format(endpoint=endpoint, cert=cert, key=key))
    with daemon(tmp_path, config):
        trusted = Robot("r1", connect=[endpoint], tls_root_ca=str(ca))
        untrusted = Robot("r1", connect=[endpoint], timeout_s=1.0)
        try:
            assert wait_ready(trusted)["lifecycle"] == "active"
            with pytest.raises(DaemonUnreachableError):
                untrusted.status()
        finally:
            trusted.close()
            untrusted.close()
