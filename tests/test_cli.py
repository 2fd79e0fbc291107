"""The command line as an operator uses it: sim runs reach their goals, bad input is refused."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nfdrive.cli import main
from nfdrive.drivers.base import ArmDriver, PlanarDriver
from nfdrive.drivers.ranges import RangeComposedDriver
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData
from nfdrive.runtime.config import load_any_config, load_config

from .daemon_helpers import free_port

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
ARENAS = CONFIGS / "arenas"
INDOOR = CONFIGS / "indoor.toml"


def sim_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, object]]:
    code = main(["sim", *args, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1])


def test_default_sim_crosses_the_papers_arena(capsys: pytest.CaptureFixture[str]) -> None:
    code, summary = sim_json(capsys)
    assert code == 0
    assert summary["outcome"] == "reached"
    assert summary["arena"] == "paper-fig2"
    assert isinstance(summary["min_clearance_m"], float)
    assert summary["min_clearance_m"] > 0.0
    # It went round the obstacles: longer than the 280-unit straight line, but not lost.
    assert 285.0 < float(summary["path_length_m"]) < 400.0  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "arena", ["clutter.toml", "corridor.toml", "gap.toml", "target_behind_obstacle.toml"]
)
def test_indoor_robot_reaches_the_goal_without_collision(
    capsys: pytest.CaptureFixture[str], arena: str
) -> None:
    code, summary = sim_json(capsys, str(INDOOR), "--arena", str(ARENAS / arena))
    assert summary["outcome"] == "reached", summary
    assert code == 0


def test_target_with_a_wall_right_behind_it_is_reached(capsys: pytest.CaptureFixture[str]) -> None:
    """The d_thres rule: the wall behind the target is farther than the target, so it is ignored
    and the robot drives straight in (path length = straight-line distance)."""
    code, summary = sim_json(
        capsys, str(INDOOR), "--arena", str(ARENAS / "target_behind_obstacle.toml")
    )
    assert code == 0
    straight = float(summary["final_x_m"])  # type: ignore[arg-type]
    assert float(summary["path_length_m"]) == pytest.approx(straight, rel=0.02)  # type: ignore[arg-type]


def test_same_seed_same_run_other_seed_other_run(capsys: pytest.CaptureFixture[str]) -> None:
    args = (str(INDOOR), "--arena", str(ARENAS / "clutter.toml"))
    _, a = sim_json(capsys, *args, "--seed", "3")
    _, b = sim_json(capsys, *args, "--seed", "3")
    _, c = sim_json(capsys, *args, "--seed", "4")
    for key in ("path_length_m", "final_x_m", "final_y_m", "ticks", "min_clearance_m"):
        assert a[key] == b[key], key
    assert a["path_length_m"] != c["path_length_m"]


def test_barn_arena_by_index(capsys: pytest.CaptureFixture[str]) -> None:
    code, summary = sim_json(
        capsys, str(CONFIGS / "barn.toml"), "--arena", f"{ARENAS / 'barn_sample.json'}#0"
    )
    assert summary["arena"] == "barn-world-1"
    assert summary["outcome"] in ("reached", "collision", "timeout", "stopped")
    assert code == (0 if summary["outcome"] == "reached" else 1)


def test_log_reads_back_tick_for_tick(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    code, summary = sim_json(
        capsys, str(INDOOR), "--arena", str(ARENAS / "gap.toml"), "--log", str(log)
    )
    assert code == 0
    data = read_log(log, LogData)
    assert not data.recovered
    # Every control tick, plus the stop command sent at shutdown when the robot still moved.
    assert data.ticks in (int(summary["ticks"]) + 1, int(summary["ticks"]) + 2)  # type: ignore[call-overload]
    assert data.linear_mps[-1] == 0.0
    assert list(data.tick) == list(range(data.ticks))
    assert data.x_m[-1] == pytest.approx(summary["final_x_m"])
    steps = [
        math.hypot(data.x_m[i + 1] - data.x_m[i], data.y_m[i + 1] - data.y_m[i])
        for i in range(data.ticks - 1)
    ]
    assert sum(steps) == pytest.approx(summary["path_length_m"])
    assert data.activation.shape == (data.ticks, 360)
    assert data.stimulus.shape == (data.ticks, 360)


def test_analyze_draws_the_papers_figures(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    log = tmp_path / "paper.mcap"
    assert main(["sim", "--log", str(log)]) == 0
    out = tmp_path / "figs"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    for name in ("fig2_path.png", "fig3_activation.png", "fig4_stimulus.png", "fig5_peak.png"):
        assert (out / name).stat().st_size > 5000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reached"] is True
    assert summary["path_length_m"] > 280.0


BAD_CONFIGS = {
    "wrong type": ('[service]\nrate_hz = "fast"\n', "service.rate_hz: expected a number"),
    "negative rate": ("[service]\nrate_hz = -5.0\n", "service.rate_hz: expected a rate"),
    "realtime priority": (
        "[service]\nrealtime_priority = 100\n",
        "service.realtime_priority: expected a SCHED_FIFO priority 1-99",
    ),
    "nan": (
        "[controller]\ncruise_speed_mps = nan\n",
        "controller.cruise_speed_mps: expected a finite",
    ),
    "unknown key": ("[controller]\nneurns = 90\n", "controller.neurns: unknown key"),
    "unknown table": ("[servce]\nrate_hz = 5.0\n", "servce: unknown key"),
    "broken toml": ("[oops\nrate_hz = 5\n", "not valid TOML"),
    "bad enum": (
        '[controller.field]\noutput = "tanh"\n',
        "controller.field.output: expected one of",
    ),
    "bad arena key": ("[driver.sim]\narena = 5\n", "driver.sim.arena: expected a path"),
    "missing arena": ('[driver.sim]\narena = "nowhere.toml"\n', "nowhere.toml"),
    "plus unknown key": ("[plus]\nhorizn_m = 1.0\n", "plus.horizn_m: unknown key"),
}


def write_config(tmp_path: Path, patch: str) -> Path:
    """The indoor config with one table replaced or added."""
    base = INDOOR.read_text()
    text = base.replace(
        '[driver.sim]\narena = "arenas/clutter.toml"',
        f'[driver.sim]\narena = "{ARENAS / "clutter.toml"}"',
    )
    path = tmp_path / "bad.toml"
    path.write_text(_merge(text, patch))
    return path


def _merge(text: str, patch: str) -> str:
    """Replace keys of the patch's first table in text (or append the table)."""
    lines = patch.strip().splitlines()
    header = lines[0]
    if header in text and len(lines) > 1 and "=" in lines[1]:
        key = lines[1].split("=")[0].strip()
        out, in_table = [], False
        for line in text.splitlines():
            if line.startswith("["):
                in_table = line.strip() == header
            if in_table and line.split("=")[0].strip() == key:
                continue
            out.append(line)
            if line.strip() == header:
                out.extend(lines[1:])
        return "\n".join(out) + "\n"
    return text + "\n" + patch


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_config_is_refused_naming_file_and_key(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    patch, expected = BAD_CONFIGS[case]
    path = write_config(tmp_path, patch)
    log = tmp_path / "never.mcap"
    assert main(["sim", str(path), "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err or "nowhere.toml" in err
    assert expected in err
    assert err.count("\n") == 1  # one message
    assert not log.exists()
    assert main(["check", str(path)]) == 2


def test_missing_robot_table_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[driver]\nname = "sim"\n[driver.sim]\narena = "a.toml"\n')
    assert main(["check", str(path)]) == 2
    assert "robot: missing key" in capsys.readouterr().err


def test_broken_arena_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    arena = tmp_path / "broken.toml"
    arena.write_text("name = 'x'\n[start]\nx_m = 0.0\n")
    log = tmp_path / "never.mcap"
    assert main(["sim", str(INDOOR), "--arena", str(arena), "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "broken.toml" in err
    assert not log.exists()


def test_check_accepts_the_shipped_configs(capsys: pytest.CaptureFixture[str]) -> None:
    for config in sorted(CONFIGS.glob("*.toml")):
        assert main(["check", str(config)]) == 0, config
    assert "ok" in capsys.readouterr().out
    for config in sorted(CONFIGS.glob("*.toml")):
        main(["check", str(config)])
        out = capsys.readouterr().out
        # Plain words only: no Python reprs of goals, paths, enums or None.
        for repr_text in ("Goal2D(", "ArmGoal(", "Path(", "<", "None", "ZenohMode"):
            assert repr_text not in out, (config, out)


def check_says(capsys: pytest.CaptureFixture[str], path: Path) -> str:
    assert main(["check", str(path)]) == 0
    out: str = capsys.readouterr().out
    return out


#: What ``nfdrive check`` says of each shipped hardware config: it starts idle, where it
#: connects, and the guards it writes to the device, with their numbers.
HARDWARE_PLANS = {
    "can_base.toml": (
        "ok: robot base1, driver can_base, 100 Hz",
        "mobile base",
        "goal      none: starts idle and waits for a goal on nfdrive/base1/cmd/goal",
        "python-can virtual channel nfdrive-base",
        # The drives' own guard against a dead master: the heartbeat consumer time written.
        "a drive that hears none for 300 ms quick-stops by itself (0x1016, 0x6007)",
        "RPDO deadline 0.2 s written to the drives",
        "an observation older than 0.25 s stops the robot",
        "zenoh     off",
        "at most 5 m/s and 1.5 rad/s",
    ),
    "mavlink_rover.toml": (
        "MAVLink 2 on udpin:127.0.0.1:14550",
        "ranges from sim_lidar",
        "no autopilot heartbeat for 2 s is a fault",
        "ArduPilot Rover stops after 3 s (GUIDED)",
        "COM_OF_LOSS_T (1 s configured here)",
        "goal      none: starts idle and waits for a goal on nfdrive/rover1/cmd/goal",
    ),
    "can_arm.toml": (
        "arm (iiwa14)",
        "goal      none: starts idle and waits for a goal on nfdrive/arm1/cmd/goal",
        "RPDO deadline 0.1 s",
    ),
}


@pytest.mark.parametrize("name", sorted(HARDWARE_PLANS))
def test_check_says_a_hardware_config_starts_idle_and_names_its_guards(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = check_says(capsys, CONFIGS / name)
    assert out.startswith(f"{CONFIGS / name}: ok: "), out
    for phrase in HARDWARE_PLANS[name]:
        assert phrase in out, (phrase, out)


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.toml")))
def test_what_check_and_the_banner_say_of_the_goal_is_what_the_run_starts_with(name: str) -> None:
    """``nfdrive check`` and the start banner read the goal from the options
    (:func:`planned_goal`); the run takes ``[goal]`` or the driver's own: the two must agree
    for every shipped config, or a config said to start idle drives off (the MAVLink rover's
    simulated lidar once brought its arena's target)."""
    from nfdrive.console import banner
    from nfdrive.kinds import create_driver, planned_goal

    config = load_any_config(CONFIGS / name)
    planned = planned_goal(config)
    driver = create_driver(config)
    assert isinstance(driver, PlanarDriver | ArmDriver)
    # The simulated worlds loaded; a device's driver stays unconfigured (nothing is touched).
    if config.driver in ("sim", "sim_arm"):
        driver.configure()
    if isinstance(driver, RangeComposedDriver):
        driver.source.open()  # a simulated lidar loads its arena, a real one is not opened
    try:
        assert planned == (getattr(config, "goal", None) or driver.suggested_goal()), name
    finally:
        driver.close()
    line = banner(config, log_path=None, zenoh=True, goal=planned)
    if planned is None:
        robot_id = config.service.robot_id
        assert f"; goal none: starts idle and waits for a goal on nfdrive/{robot_id}/cmd/goal;" in (
            line
        ), line


def test_check_says_the_goal_the_log_zenoh_and_the_live_view(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = check_says(capsys, CONFIGS / "default.toml")
    assert "goal      (280, 0) m within 3 m" in out  # the arena's: a simulated world brings it
    assert "arena paper-fig2" in out
    assert "log       off" in out
    assert "peer listening on tcp/127.0.0.1:7447, connecting to nothing" in out
    assert "multicast scouting off" in out
    assert "live view off" in out
    config = tmp_path / "logged.toml"
    log = tmp_path / "run.mcap"
    text = (CONFIGS / "default.toml").read_text()
    text = text.replace('"arenas/paper_fig2.toml"', f'"{ARENAS / "paper_fig2.toml"}"')
    text = text.replace(
        "[log]\n",
        f'[goal]\nx_m = 20.0\ny_m = 5.0\ntolerance_m = 1.0\n\n[log]\npath = "{log}"\n'
        "max_bytes = 100000000\nmax_duration_s = 600.0\n",
    )
    text = text.replace("# [foxglove]", '[foxglove]\nlisten = "127.0.0.1:8765"\n#')
    text = text.replace("realtime_priority = 0", "realtime_priority = 50")
    config.write_text(text)
    out = check_says(capsys, config)
    assert "the loop's thread on SCHED_FIFO at priority 50" in out
    assert "goal      (20, 5) m within 1 m" in out
    assert f"MCAP to {log}, a new piece every 100 MB or 600 s" in out
    assert "Foxglove WebSocket on ws://127.0.0.1:8765" in out


def test_run_daemon_prints_status_and_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    log = tmp_path / "daemon.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # Its own port: a daemon the user runs meanwhile (on the default 7447) changes nothing here.
    listen = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nfdrive", "run", "--log", str(log), "--listen", listen],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert "pose=" in first, (first, proc.poll())
        assert "peak=" in first, first
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, f"the daemon ended early ({proc.poll()})"
            if "t=" in line:
                break
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "SIGTERM" in err
    assert "interrupted" in out
    data = read_log(log, LogData)
    assert not data.recovered  # closed cleanly
    assert data.ticks > 10
    assert data.linear_mps[-1] == 0.0


def test_daemon_killed_with_sigkill_leaves_a_log_that_still_reads(tmp_path: Path) -> None:
    log = tmp_path / "killed.mcap"
    listen = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nfdrive", "run", "--log", str(log), "--listen", listen],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        lines = 0
        while lines < 6:  # about five seconds of status lines: several chunks flushed
            line = proc.stdout.readline()
            assert line, f"the daemon ended early ({proc.poll()})"
            if "t=" in line:
                lines += 1
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    data = read_log(log, LogData)
    assert data.recovered
    assert data.ticks > 50
    assert list(data.tick) == list(range(data.ticks))
    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(log), str(fixed)]) == 0
    again = read_log(fixed, LogData)
    assert not again.recovered
    assert again.ticks == data.ticks
    assert main(["analyze", str(log), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "fig2_path.png").exists()


def test_bench_nav_runs_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "nav.json"
    args = [
        "bench",
        "nav",
        str(ARENAS / "barn_sample.json"),
        "--robot",
        str(CONFIGS / "barn_nav.toml"),
    ]
    assert main([*args, "--planner", "paper", "--limit", "1", "--quiet", "--out", str(out)]) == 0
    results = json.loads(out.read_text())
    assert results  # one run, one arena, written as JSON
    assert "paper" in capsys.readouterr().out


def test_plus_mode_is_opt_in_from_the_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from nfdrive.control.planar_plus import PlanarPlusController
    from nfdrive.runtime.clock import VirtualClock
    from nfdrive.runtime.service import Service

    path = write_config(tmp_path, "[plus]\nhorizon_m = 2.0\n")
    service = Service(load_config(path), VirtualClock())
    assert isinstance(service.controller, PlanarPlusController)
    assert service.run().reached
    assert not isinstance(
        Service(load_config(INDOOR), VirtualClock()).controller, PlanarPlusController
    )
