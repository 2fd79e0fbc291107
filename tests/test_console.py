"""What ``nfdrive run`` tells its operator: the banner, one line per event with no Python
reprs, status lines only while something moves or changes, journald priorities under systemd."""

from __future__ import annotations

import io
import math
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from nfdrive.cli import main
from nfdrive.console import Console
from nfdrive.io.messages import Lifecycle
from nfdrive.io.planar import Mode
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service, Status

from .daemon_helpers import DEFAULT_CONFIG, free_port, write_config

NFDRIVE = (sys.executable, "-m", "nfdrive")
#: A Python repr of an object in user output: ``Goal2D(x_m=...``, ``RecoveryReport(source=...``.
REPR = re.compile(r"\b[A-Z][A-Za-z0-9]+\([a-z_]+=")


def pose(x_m: float) -> str:
    """Where a mobile base is, as its kind says it (``PlanarKind.describe``)."""
    return f"pose=({x_m:8.2f}, {2.0:8.2f}, {0.0:6.1f} deg)"


def motion(linear_mps: float) -> str:
    """How it moves, as its kind says it."""
    return f"v={linear_mps:5.2f} m/s w={0.0:+5.2f} rad/s"


STANDING = Status(
    tick=0,
    time_s=0.0,
    where=pose(1.0),
    motion=motion(0.0),
    distance_to_goal_m=5.0,
    peak_activation=2.5,
    mode=Mode.STOPPED,
    state=Lifecycle.ACTIVE,
    overruns=0,
    period_p99_ms=20.0,
    dropped=0,
    fault=None,
)


def test_status_lines_only_while_the_robot_moves_or_something_changes() -> None:
    out = io.StringIO()
    console = Console(out, io.StringIO())
    for second in range(5):  # standing still: one line, then silence
        console.status(replace(STANDING, time_s=float(second)))
    assert out.getvalue().count("\n") == 1
    console.status(replace(STANDING, time_s=5.0, mode=Mode.ESTOP))  # the mode changed
    assert out.getvalue().count("\n") == 2
    for second in range(6, 9):  # moving: every line
        x = 1.0 + 0.5 * (second - 5)
        console.status(replace(STANDING, time_s=float(second), where=pose(x), motion=motion(0.5)))
    assert out.getvalue().count("\n") == 5
    console.status(replace(STANDING, time_s=9.0, where=pose(2.5), fault="stale pose"))
    lines = out.getvalue().splitlines()
    assert len(lines) == 6
    assert lines[-1].endswith("fault: stale pose")
    assert lines[0].startswith("t=    0.0s pose=(    1.00,     2.00,    0.0 deg)")


def test_an_idle_status_line_says_no_goal_not_nan() -> None:
    out = io.StringIO()
    console = Console(out, io.StringIO())
    console.status(STANDING)
    console.status(replace(STANDING, distance_to_goal_m=math.nan, mode=Mode.IDLE))
    moving, idle = out.getvalue().splitlines()
    assert " goal    5.00 m v=" in moving
    assert " goal      none v=" in idle  # the same columns
    assert moving.index(" v=") == idle.index(" v=")
    assert "nan" not in idle


def test_one_line_per_event_as_a_person_reads_it() -> None:
    err = io.StringIO()
    console = Console(io.StringIO(), err)
    config = load_config(DEFAULT_CONFIG)
    result = Service(config, VirtualClock(), on_event=console.event).run()
    assert result.outcome.value == "reached"
    lines = err.getvalue().splitlines()
    assert lines[0] == "nfdrive: start: driver sim, goal (280, 0) m within 3 m"
    assert lines[-2].startswith("nfdrive: reached: tick ")  # once: not again as the outcome
    assert not [line for line in lines if "outcome_reached" in line]
    assert lines[-1] == "nfdrive: shutdown"
    assert not [line for line in lines if REPR.search(line)], lines


def test_the_daemon_opens_with_a_banner_and_keeps_stdout_for_status_lines(
    tmp_path: Path,
) -> None:
    listen = f"tcp/127.0.0.1:{free_port()}"
    config = write_config(tmp_path, "r7.toml", robot_id="r7")
    log = tmp_path / "run.mcap"
    proc = subprocess.run(
        [*NFDRIVE, "run", str(config), "--listen", listen, "--log", str(log), "--duration", "3"],
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    banner = proc.stderr.splitlines()[0]
    for part in (str(config), "robot r7", "driver sim", "50 Hz", "controller paper", listen):
        assert part in banner, (part, banner)
    assert f"log {log}" in banner
    assert "nfdrive: start: driver sim, goal (280, 0) m within 3 m" in proc.stderr
    out = proc.stdout.splitlines()
    assert all(line.startswith("t=") for line in out[:-1]), out
    # The 3 s run ends far from its goal: the summary says so in words, not "reached in -".
    assert out[-1].startswith("interrupted: goal not reached, path "), out[-1]
    assert not REPR.search(proc.stdout + proc.stderr)


def test_under_journald_each_line_carries_its_priority(tmp_path: Path) -> None:
    # systemd.exec(5): JOURNAL_STREAM is the device and inode of the stream the journal reads.
    err_path = tmp_path / "stderr"
    with err_path.open("w") as err:
        info = os.fstat(err.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{info.st_dev}:{info.st_ino}"}
        proc = subprocess.run(
            [
                *NFDRIVE,
                "run",
                str(write_config(tmp_path, "j.toml")),
                "--no-zenoh",
                "--duration",
                "2",
            ],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            timeout=90,
            check=False,
            env=env,
        )
    assert proc.returncode == 0
    lines = err_path.read_text().splitlines()
    assert lines[0].startswith("<6>nfdrive 0.1.0: config ")
    assert "; goal (280, 0) m within 3 m;" in lines[0]  # the arena's, in the banner too
    assert "<6>nfdrive: start: driver sim, goal (280, 0) m within 3 m" in lines
    assert all(re.match(r"<[0-7]>", line) for line in lines), lines
    assert not proc.stdout.startswith("<")  # stdout is a pipe here, not the journal


def test_log_recover_says_what_it_copied(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, copy = tmp_path / "run.mcap", tmp_path / "copy.mcap"
    assert main(["sim", str(DEFAULT_CONFIG), "--timeout", "1", "--log", str(log)]) == 1
    capsys.readouterr()
    assert main(["log", "recover", str(log), str(copy)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{copy}: ")
    assert f"messages copied from {log} (" in out
    assert "/nfdrive/state 51" in out  # 1 s at 50 Hz: ticks 0 to 50
    assert not REPR.search(out)


def test_library_warnings_go_through_logging_with_their_priority(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import logging

    from nfdrive.console import setup_logging

    with (tmp_path / "journal").open("w") as stream:
        info = os.fstat(stream.fileno())
        monkeypatch.setenv("JOURNAL_STREAM", f"{info.st_dev}:{info.st_ino}")
        levels = {name: logging.getLogger(name).level for name in ("", "nfdrive")}
        handler = setup_logging(stream)
        try:
            logging.getLogger("nfdrive.drivers").warning("nfdrive: sim: warning: %s", "low")
            logging.getLogger("nfdrive.drivers.can").error("bus off")
            logging.getLogger("nfdrive.drivers").debug("not shown")
        finally:
            logging.getLogger().removeHandler(handler)
            for name, level in levels.items():
                logging.getLogger(name).setLevel(level)
    text = (tmp_path / "journal").read_text()
    assert text == "<4>nfdrive: sim: warning: low\n<3>bus off\n"


def test_a_start_up_that_fails_is_one_line_without_a_banner(tmp_path: Path) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        listen = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        proc = subprocess.run(
            [*NFDRIVE, "run", str(write_config(tmp_path, "busy.toml")), "--listen", listen],
            capture_output=True,
            text=True,
            timeout=90,
            check=False,
        )
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(
        f"nfdrive: error: zenoh: cannot open a session (listen ['{listen}'])"
    )
    assert proc.stdout == ""


def test_the_banner_of_a_hardware_config_says_it_starts_idle_and_where_to_send_a_goal() -> None:
    from nfdrive.console import banner
    from nfdrive.kinds import planned_goal

    config = load_config(DEFAULT_CONFIG.parent / "can_base.toml")
    line = banner(config, log_path=None, zenoh=True, goal=planned_goal(config))
    assert "driver can_base, 100 Hz, controller paper;" in line
    assert "; goal none: starts idle and waits for a goal on nfdrive/base1/cmd/goal;" in line
    assert line.endswith("; zenoh off; log off")  # [zenoh] enabled = false in that file
