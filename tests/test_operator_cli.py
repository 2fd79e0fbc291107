"""The operator's shell commands against a real daemon (the simulated robot, its own process) on
loopback Zenoh: each command, its output and exit code, credentials kept off the command line,
and what an operator sees when no daemon listens."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import orjson
import pytest

from nfdrive.cli import main
from nfdrive.client import Robot
from nfdrive.operate import EXIT_BAD_INPUT, EXIT_NO_DAEMON, EXIT_OK, EXIT_REFUSED

from .daemon_helpers import (
    PASSWORDS,
    acl_config,
    daemon,
    free_port,
    wait_for,
    wait_ready,
    write_config,
)

#: The console script, as this interpreter runs it.
NFDRIVE = (sys.executable, "-m", "nfdrive")
#: Long enough for a daemon on a loaded machine: a command returns as soon as it is answered.
TIMEOUT = ["--timeout", "20"]


@pytest.fixture
def endpoint(tmp_path: Path) -> Iterator[str]:
    """A daemon of robot r1 (the default robot in the paper's arena) listening here."""
    where = f"tcp/127.0.0.1:{free_port()}"
    with daemon(tmp_path, write_config(tmp_path, "r1.toml"), "--listen", where):
        with Robot("r1", connect=[where]) as robot:
            wait_ready(robot)
        yield where


def nfdrive(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """``nfdrive ARGS`` in this process: exit code, stdout, stderr."""
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def status(capsys: pytest.CaptureFixture[str], endpoint: str) -> dict[str, object]:
    code, out, _ = nfdrive(capsys, "status", "--json", "--connect", endpoint, *TIMEOUT)
    assert code == EXIT_OK
    reply: dict[str, object] = orjson.loads(out)["status"]
    return reply


def speed(capsys: pytest.CaptureFixture[str], endpoint: str) -> float:
    command = status(capsys, endpoint)["command"]
    assert isinstance(command, dict)
    return float(command["linear_mps"])


def test_each_command_drives_the_daemon_and_says_what_it_did(
    capsys: pytest.CaptureFixture[str], endpoint: str
) -> None:
    at = ["--connect", endpoint, *TIMEOUT]
    code, out, _ = nfdrive(capsys, "status", *at)
    assert code == EXIT_OK
    assert out.startswith("r1: active, moving")
    assert "goal     (280, 0) m within 3 m" in out  # the arena's goal, as a person reads it

    # A base's goal is on the ground: a height is refused, and the goal stays the arena's.
    code, out, err = nfdrive(capsys, "goal", "30", "-10", "--z", "1", *at)
    assert (code, out) == (EXIT_REFUSED, "")
    assert "r1 is a mobile base (planar): its goal is X Y on the ground" in err
    assert "--z is for an arm" in err
    assert status(capsys, endpoint)["goal"] == {"x_m": 280.0, "y_m": 0.0, "tolerance_m": 3.0}

    code, out, _ = nfdrive(capsys, "goal", "30", "-10", "--tolerance", "2", *at)
    assert (code, out) == (EXIT_OK, "r1: goal (30, -10) m within 2 m: accepted\n")
    # Accepted on the daemon's Zenoh thread, applied by the loop before its next tick.
    new_goal = {"x_m": 30.0, "y_m": -10.0, "tolerance_m": 2.0}
    wait_for(lambda: status(capsys, endpoint)["goal"] == new_goal, 10.0, "the new goal")

    code, out, _ = nfdrive(capsys, "params", *at)
    assert code == EXIT_OK
    assert "cruise_speed_mps" in out
    assert "(0, 5]" in out  # bounded by the robot's 5 m/s
    code, out, _ = nfdrive(capsys, "params", "set", "cruise_speed_mps", "1.5", *at)
    assert (code, out) == (EXIT_OK, "r1: cruise_speed_mps = 1.5 (applied between ticks)\n")
    wait_for(
        lambda: nfdrive(capsys, "params", "get", "cruise_speed_mps", *at)[1] == "1.5\n",
        10.0,
        "the new cruise speed",
    )
    # The robot holds to it (1.5 m/s; the ramp down from 5 m/s takes well under a second).
    wait_for(lambda: 0.0 < speed(capsys, endpoint) <= 1.5 + 1e-9, 10.0, "1.5 m/s")

    code, out, _ = nfdrive(capsys, "stop", *at)
    assert code == EXIT_OK
    assert out.startswith("r1: stopping")
    wait_for(lambda: speed(capsys, endpoint) == 0.0, 10.0, "the stop")
    assert status(capsys, endpoint)["mode"] == "stopped"

    code, out, _ = nfdrive(capsys, "estop", *at)
    assert code == EXIT_OK
    assert out.startswith("r1: e-stop latched")
    wait_for(lambda: status(capsys, endpoint)["mode"] == "estop", 10.0, "the e-stop")

    code, out, err = nfdrive(capsys, "resume", *at)
    assert (code, out) == (EXIT_REFUSED, "")
    assert "nfdrive: refused: r1 cmd/resume: e-stop is latched: send cmd/reset first" in err

    code, out, _ = nfdrive(capsys, "reset", *at)
    assert code == EXIT_OK
    assert "stopped until nfdrive resume" in out
    code, out, _ = nfdrive(capsys, "resume", *at)
    assert (code, out) == (EXIT_OK, "r1: moving again\n")
    wait_for(lambda: speed(capsys, endpoint) > 0.5, 10.0, "motion after the resume")


def test_a_refused_command_exits_1_with_the_reason_from_the_shell(endpoint: str) -> None:
    # The console script as an operator runs it: a value out of bounds is refused by the
    # daemon, which names the parameter and the bounds; nothing changes.
    proc = subprocess.run(
        [*NFDRIVE, "params", "set", "speed_beta", "99", "--connect", endpoint, *TIMEOUT],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == EXIT_REFUSED, proc.stderr
    assert "set.speed_beta: expected a value in (0.0, 20.0], got 99.0" in proc.stderr
    assert proc.stdout == ""
    with Robot("r1", connect=[endpoint], timeout_s=20.0) as robot:
        assert robot.params()["params"]["speed_beta"] == 1.0


def test_no_daemon_says_where_it_looked_and_exits_3() -> None:
    where = f"tcp/127.0.0.1:{free_port()}"  # nothing listens here
    proc = subprocess.run(
        [*NFDRIVE, "estop", "--connect", where, "--timeout", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == EXIT_NO_DAEMON
    assert f"nfdrive: error: no daemon answered at {where} (robot r1, waited 1 s)" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_arguments_exit_2_naming_the_problem(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["goal", "1", "nan"])
    assert exit_info.value.code == EXIT_BAD_INPUT
    assert "expected a finite number, got 'nan'" in capsys.readouterr().err
    code, _, err = nfdrive(capsys, "params", "set", "speed_beta")
    assert code == EXIT_BAD_INPUT
    assert "params set: expected KEY VALUE" in err
    bad = tmp_path / "credentials"
    bad.write_text("operator\n")
    code, _, err = nfdrive(capsys, "stop", "--credentials", str(bad))
    assert code == EXIT_BAD_INPUT
    assert f"{bad}: expected one line user:password" in err


def test_credentials_from_a_file_or_the_environment_never_the_command_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    where = f"tcp/127.0.0.1:{free_port()}"
    with daemon(tmp_path, acl_config(tmp_path, where)):
        with Robot("r1", connect=[where], user="operator", password="op-secret") as robot:
            wait_ready(robot)
        at = ["--connect", where, *TIMEOUT]
        secret = tmp_path / "operator.credentials"
        secret.write_text(f"operator:{PASSWORDS['operator']}\n")
        secret.chmod(0o644)
        code, out, err = nfdrive(capsys, "goal", "20", "5", "--credentials", str(secret), *at)
        assert (code, out) == (EXIT_OK, "r1: goal (20, 5) m within 3 m: accepted\n")
        assert f"{secret}: others may read it (chmod 600 {secret})" in err
        secret.chmod(0o600)
        code, out, err = nfdrive(capsys, "goal", "20", "5", "--credentials", str(secret), *at)
        assert (code, out, err) == (EXIT_OK, "r1: goal (20, 5) m within 3 m: accepted\n", "")

        monkeypatch.setenv("NFDRIVE_PASSWORD", PASSWORDS["operator"])
        code, out, _ = nfdrive(capsys, "goal", "25", "5", "--user", "operator", *at)
        assert (code, out) == (EXIT_OK, "r1: goal (25, 5) m within 3 m: accepted\n")
        monkeypatch.setenv("NFDRIVE_USER", "operator")
        wait_for(
            lambda: "goal     (25, 5) m within 3 m" in nfdrive(capsys, "status", *at)[1],
            10.0,
            "the goal in the status, with the user from the environment",
        )

        # A wrong password gets nothing at all from a daemon with access control.
        monkeypatch.setenv("NFDRIVE_PASSWORD", "guess")
        code, _, err = nfdrive(capsys, "estop", "--connect", where, "--timeout", "2")
        assert code == EXIT_NO_DAEMON
        assert f"no daemon answered at {where}" in err
        # A user without a password is refused before anything is sent.
        monkeypatch.delenv("NFDRIVE_PASSWORD")
        code, _, err = nfdrive(capsys, "estop", *at)
        assert code == EXIT_BAD_INPUT
        assert "user 'operator': no password: set $NFDRIVE_PASSWORD" in err
        # And a password without a user.
        monkeypatch.setenv("NFDRIVE_PASSWORD", "op-secret")
        monkeypatch.delenv("NFDRIVE_USER")
        code, _, err = nfdrive(capsys, "estop", *at)
        assert code == EXIT_BAD_INPUT
        assert "$NFDRIVE_PASSWORD is set: give the user too (--user or $NFDRIVE_USER)" in err


def test_the_monitor_takes_its_password_from_the_environment(tmp_path: Path) -> None:
    where = f"tcp/127.0.0.1:{free_port()}"
    with daemon(tmp_path, acl_config(tmp_path, where)):
        with Robot("r1", connect=[where], user="viewer", password="view-secret") as robot:
            wait_ready(robot)
        env = {**os.environ, "NFDRIVE_USER": "viewer", "NFDRIVE_PASSWORD": PASSWORDS["viewer"]}
        proc = subprocess.run(
            [*NFDRIVE, "monitor", "--connect", where, "--period", "1", "--duration", "6"],
            capture_output=True,
            text=True,
            timeout=90,
            check=False,
            env=env,
        )
    assert proc.returncode == 0, proc.stderr
    rows = [line for line in proc.stdout.splitlines() if line.startswith("r1 ")]
    assert rows, proc.stdout  # the viewer saw the robot
    assert "active" in rows[-1]
