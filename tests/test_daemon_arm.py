"""The arm as a daemon over Zenoh, in its own process on loopback: the paper's fig. 8 scene
driven by ``cmd/goal``, the arm's state, the e-stop and reset, ``params`` and the monitor.
(The CAN arm recovered by ``cmd/reset`` over Zenoh is in ``test_can_arm.py``, beside its rig.)"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from nfdrive.client import CommandRefusedError, Robot
from nfdrive.kinematics import forward_kinematics
from nfdrive.sim.arm import FIGURE8

from .daemon_helpers import Process, daemon, free_port, wait_for, wait_ready

REPO = Path(__file__).resolve().parents[1]
FIG8 = REPO / "configs" / "arm_fig8.toml"


def flange(state: dict[str, object]) -> tuple[float, float, float]:
    where = state["flange"]
    assert isinstance(where, dict)
    return float(where["x_m"]), float(where["y_m"]), float(where["z_m"])


@pytest.fixture
def arm_daemon(tmp_path: Path) -> Iterator[tuple[Process, Robot, tuple[float, float, float], str]]:
    """The fig. 8 config, aimed at where the flange starts (so the arm holds still until a goal
    comes over Zenoh), as a daemon listening on a free loopback port."""
    start = forward_kinematics(FIGURE8.arm_model, FIGURE8.start_rad).position_m
    x, y, z = (float(v) for v in start)
    config = tmp_path / "arm.toml"
    config.write_text(
        FIG8.read_text() + f"\n[goal]\nx_m = {x!r}\ny_m = {y!r}\nz_m = {z!r}\ntolerance_m = 0.01\n"
    )
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with daemon(tmp_path, config, "--listen", endpoint) as process:
        robot = Robot("arm1", connect=[endpoint])
        try:
            wait_ready(robot)
            yield process, robot, (x, y, z), endpoint
        finally:
            robot.close()


def test_an_arm_daemon_is_driven_through_the_fig8_scene_over_zenoh(arm_daemon) -> None:  # type: ignore[no-untyped-def]
    process, robot, start, _ = arm_daemon
    wait_for(lambda: robot.state()["mode"] == "reached", 10.0, "the arm at its start goal")
    state = robot.state()
    assert state["lifecycle"] == "active"
    assert len(state["positions_rad"]) == 7
    assert math.dist(flange(state), start) < 0.01
    assert robot.status()["kind"] == "arm"
    # Bad goals are refused naming the problem, and change nothing.
    with pytest.raises(CommandRefusedError, match="z_m: missing key"):
        robot.set_goal(0.6, 0.15, 0.01)
    with pytest.raises(CommandRefusedError, match="outside the arm's reach"):
        robot.set_goal(3.0, 0.0, 0.01, z_m=0.4)
    with pytest.raises(CommandRefusedError, match="tolerance_m: expected a positive value"):
        robot.set_goal(0.6, 0.15, -1.0, z_m=0.4)
    assert robot.status()["goal"]["x_m"] == pytest.approx(start[0])
    # The fig. 8 target: over the ball, to the goal.
    goal = FIGURE8.goal_m
    reply = robot.set_goal(float(goal[0]), float(goal[1]), 0.01, z_m=float(goal[2]))
    assert reply["ok"] is True
    echo = {
        "x_m": float(goal[0]),
        "y_m": float(goal[1]),
        "z_m": float(goal[2]),
        "tolerance_m": 0.01,
    }
    # Applied by the loop between two ticks: the status shows it from the next one on.
    wait_for(lambda: robot.status()["goal"] == echo, 2.0, "the new goal in the status")
    wait_for(lambda: robot.state()["mode"] == "moving", 5.0, "the arm on its way")
    # The fig. 8 run takes 4.4 s at full rate: a no-hang bound for a loaded machine.
    wait_for(lambda: robot.state()["mode"] == "reached", 60.0, "the arm at the fig. 8 target")
    # Within the tolerance (and what the flange may coast past its edge in a tick).
    assert math.dist(flange(robot.state()), tuple(goal)) < 0.02
    # Params: read and set within the kind's bounds.
    assert robot.params()["params"]["cruise_speed_mps"] == pytest.approx(0.2)
    with pytest.raises(CommandRefusedError, match=r"set\.cruise_speed_mps: expected a value"):
        robot.set_params(cruise_speed_mps=5.0)
    robot.set_params(cruise_speed_mps=0.1)
    wait_for(
        lambda: robot.params()["params"]["cruise_speed_mps"] == pytest.approx(0.1),
        2.0,
        "the new speed, applied between two ticks",
    )
    # The e-stop holds the last commanded joints until reset and resume.
    robot.set_goal(*start[:2], 0.01, z_m=start[2])
    wait_for(lambda: robot.state()["mode"] == "moving", 5.0, "the arm on its way back")
    robot.estop()
    wait_for(lambda: robot.state()["mode"] == "estop", 2.0, "the e-stop")
    held = robot.state()["command_rad"]
    time.sleep(0.3)
    assert robot.state()["command_rad"] == held
    with pytest.raises(CommandRefusedError, match="e-stop is latched"):
        robot.resume()
    robot.reset()
    wait_for(lambda: robot.state()["mode"] == "stopped", 2.0, "stopped after the reset")
    assert robot.state()["command_rad"] == held
    robot.resume()
    wait_for(lambda: robot.state()["mode"] == "reached", 60.0, "the arm back at its start")
    assert np.allclose(flange(robot.state()), start, atol=0.02)
    assert process.proc.poll() is None


def test_the_monitor_shows_an_arm(arm_daemon, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    process, robot, start, endpoint = arm_daemon
    wait_for(lambda: robot.state()["mode"] == "reached", 10.0, "the arm at its start goal")
    monitor = Process(
        ["monitor", "--connect", endpoint, "--period", "0.5", "--duration", "4"],
        tmp_path / "monitor.out",
    )
    try:
        assert monitor.wait(60.0) == 0
        lines = [line for line in monitor.output().splitlines() if line.startswith("arm1 ")]
    finally:
        monitor.end()
    assert lines, monitor.output()
    # The arm's row: alive, active, holding at its goal, its flange's x and y.
    words = lines[-1].split()
    assert words[1:4] == ["yes", "active", "reached"]
    assert float(words[4]) == pytest.approx(start[0], abs=0.01)
    assert float(words[5]) == pytest.approx(start[1], abs=0.01)
    assert process.proc.poll() is None


def test_nfdrive_goal_takes_an_arms_height_from_z_and_refuses_a_goal_without_one(
    arm_daemon: tuple[Process, Robot, tuple[float, float, float], str],
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``nfdrive goal X Y --z Z`` aims an arm; without ``--z`` it is refused naming the option
    (no height is guessed), and the arm keeps its goal."""
    from nfdrive.cli import main
    from nfdrive.operate import EXIT_OK, EXIT_REFUSED

    _, robot, start, endpoint = arm_daemon
    at = ["--robot", "arm1", "--connect", endpoint, "--timeout", "20"]
    capsys.readouterr()
    assert main(["goal", "0.6", "0.15", *at]) == EXIT_REFUSED
    out, err = capsys.readouterr()
    assert out == ""
    assert "arm1 is an arm: its goal is a point in space: give --z Z (metres, base frame)" in err
    assert robot.status()["goal"]["x_m"] == pytest.approx(start[0])
    goal = FIGURE8.goal_m
    x, y, z = (f"{float(v)!r}" for v in goal)
    assert main(["goal", x, y, "--z", z, "--tolerance", "0.01", *at]) == EXIT_OK
    out = capsys.readouterr().out
    assert (
        out == f"arm1: goal ({float(x):g}, {float(y):g}, {float(z):g}) m within 0.01 m: accepted\n"
    )
    echo = {"x_m": float(x), "y_m": float(y), "z_m": float(z), "tolerance_m": 0.01}
    wait_for(lambda: robot.status()["goal"] == echo, 10.0, "the new goal in the status")
    assert main(["status", *at]) == EXIT_OK
    text = capsys.readouterr().out
    assert f"  goal     ({float(x):g}, {float(y):g}, {float(z):g}) m within 0.01 m" in text
    assert "  flange   (" in text
    # The fig. 8 run takes 4.4 s at full rate: a no-hang bound for a loaded machine.
    wait_for(lambda: robot.state()["mode"] == "reached", 60.0, "the arm at the fig. 8 target")
    assert math.dist(flange(robot.state()), tuple(float(v) for v in goal)) < 0.02
