"""A fleet through one router with access control on, in separate processes on loopback."""

from __future__ import annotations

import signal
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from nfdrive.client import DaemonUnreachableError, Fleet, Robot
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData

from .daemon_helpers import (
    PASSWORDS,
    Process,
    client_config,
    daemon,
    free_port,
    make_certificates,
    raw_session,
    router,
    wait_for,
    wait_ready,
)


def test_three_daemons_one_router_monitor_sees_one_vanish(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    configs = {rid: client_config(tmp_path, rid, endpoint, acl=True) for rid in ("r1", "r2", "r3")}
    with (
        router(tmp_path, endpoint, acl=True),
        daemon(tmp_path, configs["r1"], name="r1"),
        daemon(tmp_path, configs["r2"], name="r2") as r2,
        daemon(tmp_path, configs["r3"], name="r3"),
        ExitStack() as stack,
    ):
        session = raw_session(endpoint, "viewer")
        stack.callback(session.close)
        fleet = Fleet(session)
        stack.callback(fleet.close)
        operator = Robot("r1", connect=[endpoint], user="operator", password=PASSWORDS["operator"])
        stack.callback(operator.close)
        viewer = Robot("r1", session=session, timeout_s=1.0)
        stack.callback(viewer.close)
        wait_ready(operator, 30.0)  # the router is up: a client session can open now
        # A viewer claiming to be r2: a token shaped like a daemon's.
        stranger = raw_session(endpoint, "viewer", mode="client")
        stack.callback(stranger.close)
        token = stranger.liveliness().declare_token("nfdrive/r2/alive/0123456789abcdef")
        stack.callback(token.undeclare)

        def alive() -> list[str]:
            return sorted(v.robot_id for v in fleet.robots() if v.alive)

        wait_for(lambda: alive() == ["r1", "r2", "r3"], 30.0, "three robots")
        viewing = ["--user", "viewer", "--password", PASSWORDS["viewer"]]
        monitor = Process(
            ["monitor", "--connect", endpoint, "--duration", "3", "--period", "1", *viewing],
            tmp_path / "monitor.out",
        )
        assert monitor.wait(30.0) == 0
        table = monitor.output()
        monitor.end()
        for rid in ("r1", "r2", "r3"):
            assert f"\n{rid} " in table, table
        # Roles hold through the router: the operator commands, the viewer only watches.
        operator.set_goal(10.0, 10.0)
        wait_for(lambda: viewer.status()["goal"]["x_m"] == 10.0, 5.0, "the operator's goal")
        with pytest.raises(DaemonUnreachableError):
            viewer.estop()
        assert viewer.status()["mode"] == "moving"
        r2.signal(signal.SIGKILL)
        # Gone when its own token goes: the stranger's was never let through.
        wait_for(lambda: alive() == ["r1", "r3"], 15.0, "r2 to vanish")
        assert [v.alive for v in fleet.robots() if v.robot_id == "r2"] == [False]


def test_robot_keeps_driving_while_the_router_is_down(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "r1.mcap"
    config = client_config(tmp_path, "r1", endpoint, acl=True)
    with (
        router(tmp_path, endpoint, acl=True, name="router1") as first,
        daemon(tmp_path, config, "--log", str(log)) as process,
    ):
        robot = Robot("r1", connect=[endpoint], user="viewer", password=PASSWORDS["viewer"])
        try:
            wait_ready(robot, 30.0)
            before = robot.state()
            first.end()  # the router dies mid-run
            time.sleep(3.0)
            with router(tmp_path, endpoint, acl=True, name="router2"):
                wait_for(lambda: _state_or_none(robot) is not None, 30.0, "reconnection")
                after = robot.state()
                process.signal(signal.SIGTERM)
                process.wait(10.0)
        finally:
            robot.close()
    # The robot drove on while nobody could see it: the log has every tick.
    assert after["tick"] > before["tick"] + 100
    data = read_log(log, LogData)
    assert list(data.tick) == list(range(data.ticks))
    outage = (data.stamp_ns > before["stamp_ns"]) & (data.stamp_ns < after["stamp_ns"])
    assert data.ticks > 0
    assert float(data.x_m[outage][-1] - data.x_m[outage][0]) > 5.0
    print(f"overruns during the run: {int(data.overruns[-1])} in {data.ticks} ticks")


def test_a_fleet_over_tls_with_access_control(tmp_path: Path) -> None:
    ca, cert, key = make_certificates(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    tls = f'tls_certificate = "{cert}"\ntls_private_key = "{key}"\n'
    config = client_config(tmp_path, "r1", endpoint, acl=True)
    config.write_text(config.read_text() + f'tls_root_ca = "{ca}"\n')
    with (
        router(tmp_path, endpoint, acl=True, extra=tls),
        daemon(tmp_path, config),
        ExitStack() as stack,
    ):
        operator = Robot(
            "r1",
            connect=[endpoint],
            user="operator",
            password=PASSWORDS["operator"],
            tls_root_ca=str(ca),
        )
        stack.callback(operator.close)
        untrusted = Robot("r1", connect=[endpoint], user="operator", password=PASSWORDS["operator"])
        stack.callback(untrusted.close)
        assert wait_ready(operator, 30.0)["lifecycle"] == "active"
        operator.set_goal(10.0, 10.0)
        wait_for(lambda: operator.status()["goal"]["x_m"] == 10.0, 5.0, "the operator's goal")
        untrusted.timeout_s = 1.0
        with pytest.raises(DaemonUnreachableError):
            untrusted.status()


def _state_or_none(robot: Robot) -> dict[str, object] | None:
    try:
        return robot.state(timeout_s=0.5)
    except DaemonUnreachableError:
        return None
