"""``nfdrive replay``: a log fed through the controller again reproduces every command bit for
bit (a simulator log, a real-time daemon log with operator commands, a log cut short by
SIGKILL, a split log); with edited settings it reports what the controller would have done."""

from __future__ import annotations

import dataclasses
import json
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from nfdrive.cli import EXIT_BAD_INPUT, EXIT_OK, main
from nfdrive.client import Robot
from nfdrive.errors import ConfigError
from nfdrive.io.arm.log import ArmLogData
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData
from nfdrive.replay.config import Edits, parse_set
from nfdrive.replay.planar import logged_trace, planar_settings, replay_planar
from nfdrive.replay.run import replay
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service

from .daemon_helpers import daemon, free_port, wait_for, wait_ready, write_config
from .foxglove_helpers import assert_every_channel_valid, log_channels

#: Simulated seconds of the simulator log (the paper's arena; the goal is not reached so soon).
SIM_SECONDS = 12.0


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log of ``nfdrive sim`` (virtual clock) in the paper's arena."""
    folder = tmp_path_factory.mktemp("sim")
    config = load_config()
    config = dataclasses.replace(
        config, service=dataclasses.replace(config.service, timeout_s=SIM_SECONDS)
    )
    path = folder / "sim.mcap"
    Service(config, VirtualClock(), log_path=path).run()
    return path


def _moving(robot: Robot, speed_mps: float = 0.5) -> Callable[[], bool]:
    return lambda: float(robot.state()["command"]["linear_mps"]) > speed_mps


def _operate(robot: Robot) -> None:
    """What an operator does to a running robot: every command that feeds the loop."""
    wait_for(_moving(robot, 1.0), 20.0, "the robot to move")
    robot.set_params(cruise_speed_mps=2.0, heading_gain_per_s=3.0)
    robot.set_goal(40.0, 15.0, 1.0)
    wait_for(_moving(robot), 10.0, "motion towards the new goal")
    robot.stop()
    wait_for(lambda: robot.state()["mode"] == "stopped", 5.0, "the stop")
    robot.resume()
    wait_for(_moving(robot), 10.0, "motion after resume")
    robot.estop()
    wait_for(lambda: robot.state()["mode"] == "estop", 5.0, "the e-stop")
    robot.reset()
    robot.resume()
    wait_for(_moving(robot), 10.0, "motion after reset and resume")


def _drive_on(robot: Robot, ticks: int) -> None:
    last = int(robot.state()["tick"])
    wait_for(lambda: int(robot.state()["tick"]) >= last + ticks, 30.0, f"{ticks} more ticks")


@pytest.fixture(scope="module")
def daemon_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two logs of ``nfdrive run --log`` (real time, sim driver) with an operator's commands:
    one ended by SIGTERM, one cut short by SIGKILL."""
    folder = tmp_path_factory.mktemp("daemon")
    logs = []
    for name, sig in (("term", signal.SIGTERM), ("kill", signal.SIGKILL)):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = write_config(folder, f"{name}.toml")
        log = folder / f"{name}.mcap"
        with daemon(folder, config, "--listen", endpoint, "--log", str(log), name=name) as proc:
            robot = Robot("r1", connect=[endpoint])
            try:
                wait_ready(robot)
                _operate(robot)
                # Drive on for 4 s more: the killed log holds several flushed chunks.
                _drive_on(robot, 200)
            finally:
                robot.close()
            proc.signal(sig)
            proc.wait(20.0)
        logs.append(log)
    return logs[0], logs[1]


def _assert_bit_exact(summary: dict[str, Any]) -> None:
    assert summary["first_divergence"] is None, summary["first_divergence"]
    assert summary["exact"] is True
    assert summary["agrees"] is True
    assert summary["ticks_differing"] == 0
    assert summary["modes"]["ticks_differing"] == 0


def _assert_replayable_and_valid(log: Path) -> None:
    """The run header carries the effective config (no ``[zenoh]``: it may hold credentials)
    and every channel, the fields replay reads included, is valid in its schema."""
    channels = log_channels(log)
    assert_every_channel_valid(channels)
    for topic in ("/nfdrive/run", "/nfdrive/arm/run"):
        for header in channels.messages.get(topic, []):
            effective = header["effective_config"]
            assert "controller" in effective
            assert "service" in effective
            assert "zenoh" not in effective


def test_a_simulator_log_replays_bit_exact(sim_log: Path, tmp_path: Path) -> None:
    _assert_replayable_and_valid(sim_log)
    summary = replay([sim_log], tmp_path / "out")
    _assert_bit_exact(summary)
    assert summary["log"]["clock"] == "virtual"
    assert summary["log"]["ticks"] == round(SIM_SECONDS * 50)
    assert summary["log"]["settings_from"].endswith("(recorded effective config)")
    # The CLI says so with exit code 0 and a line naming it.
    assert main(["replay", str(sim_log), "--out", str(tmp_path / "cli")]) == EXIT_OK
    assert (tmp_path / "cli" / "replay.json").is_file()


def test_a_real_time_daemon_log_with_operator_commands_replays_bit_exact(
    daemon_logs: tuple[Path, Path], tmp_path: Path
) -> None:
    log, _ = daemon_logs
    _assert_replayable_and_valid(log)
    data = read_log(log, LogData)
    kinds = {event.kind for event in data.events}
    assert {"params", "goal", "stop", "resume", "estop", "reset"} <= kinds
    summary = replay([log], tmp_path)
    _assert_bit_exact(summary)
    assert summary["log"]["clock"] == "realtime"
    assert summary["log"]["missing_ticks"] == []
    modes = summary["modes"]["logged"]
    assert modes["stopped"] > 0
    assert modes["estop"] > 0
    assert modes["moving"] > 0


def test_without_the_operator_commands_the_replay_diverges_where_they_were_applied(
    daemon_logs: tuple[Path, Path],
) -> None:
    """The comparison can fail: a replay that ignores the logged params and goal events
    diverges at the first of them."""
    data = read_log(daemon_logs[0], LogData)
    first_input = min(e.stamp_ns for e in data.events if e.kind in ("params", "goal"))
    blind = dataclasses.replace(
        data, events=tuple(e for e in data.events if e.kind not in ("params", "goal"))
    )
    replayed = replay_planar(blind, planar_settings(blind))
    logged = logged_trace(blind)
    same = np.isclose(replayed.linear_mps, logged.linear_mps, rtol=0.0, atol=0.0) & np.isclose(
        replayed.angular_radps, logged.angular_radps, rtol=0.0, atol=0.0
    )
    first_difference = int(blind.stamp_ns[logged.index[np.flatnonzero(~same)[0]]])
    assert first_difference >= first_input
    assert same[: int(np.searchsorted(blind.stamp_ns[logged.index], first_input))].all()


def test_a_log_cut_short_by_sigkill_is_recovered_and_replays_bit_exact(
    daemon_logs: tuple[Path, Path], tmp_path: Path
) -> None:
    _, killed = daemon_logs
    summary = replay([killed], tmp_path)
    assert summary["log"]["recovered"] is True
    [(source, copy)] = summary["log"]["recovered_copies"]
    assert source == str(killed)
    assert Path(copy).is_file()
    assert summary["log"]["ticks"] > 100
    _assert_bit_exact(summary)


def _rewrite(source: Path, destination: Path, change: Callable[[str, int, Any], Any]) -> None:
    """Copy a log message by message; ``change(topic, tick, message)`` returns the message to
    write (possibly altered) or None to leave it out. nfdrive's JSON channels come decoded,
    Foxglove's protobuf ones as their bytes. Run header and scene have tick -1, events -2; a
    tick's messages share its log time (the state's ``tick`` says which)."""
    with source.open("rb") as stream:
        ticks = {
            message.log_time: int(orjson.loads(message.data)["tick"])
            for _, _, message in make_reader(stream).iter_messages(topics=["/nfdrive/state"])
        }
    with source.open("rb") as stream, destination.open("wb") as out:
        reader = make_reader(stream)
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start()
        ids: dict[int, int] = {}
        schemas: dict[int, int] = {}
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        for channel in summary.channels.values():
            ids[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, schemas[channel.schema_id]
            )
        for _, channel, message in reader.iter_messages(log_time_order=True):
            is_json = channel.message_encoding == "json"
            decoded = orjson.loads(message.data) if is_json else message.data
            if channel.topic in ("/nfdrive/run", "/nfdrive/scene"):
                tick = -1
            elif channel.topic in ("/nfdrive/event", "/nfdrive/log"):
                tick = -2
            else:
                tick = ticks[message.log_time]
            kept = change(channel.topic, tick, decoded)
            if kept is not None:
                writer.add_message(
                    ids[channel.id],
                    message.log_time,
                    orjson.dumps(kept) if is_json else kept,
                    message.publish_time,
                    message.sequence,
                )
        writer.finish()  # type: ignore[no-untyped-call]


def test_a_split_log_replays_as_the_whole(sim_log: Path, tmp_path: Path) -> None:
    """Pieces of one run (each with the run header, as a rotating recorder writes them) in a
    folder, or as files in any order, replay as the whole log does."""
    whole = read_log(sim_log, LogData)
    cut = int(whole.tick[whole.ticks // 2])
    folder = tmp_path / "pieces"
    folder.mkdir()
    first, second = folder / "part-0.mcap", folder / "part-1.mcap"
    _rewrite(sim_log, first, lambda topic, tick, m: m if tick < cut else None)
    _rewrite(sim_log, second, lambda topic, tick, m: m if tick < 0 or tick >= cut else None)
    assert read_log(first, LogData).ticks < whole.ticks
    by_folder = replay([folder], tmp_path / "a")
    by_files = replay([second, first], tmp_path / "b")
    for summary in (by_folder, by_files):
        _assert_bit_exact(summary)
        assert summary["log"]["ticks"] == len(logged_trace(whole).index)
        assert summary["log"]["files"] == [str(first), str(second)]


def test_a_log_split_by_the_recorders_rotation_replays_bit_exact(tmp_path: Path) -> None:
    """The pieces ``[log] max_duration_s`` makes (run.mcap, run.1.mcap, ...) in a folder
    replay as one log, every tick once."""
    config = load_config()
    config = dataclasses.replace(
        config,
        service=dataclasses.replace(config.service, timeout_s=SIM_SECONDS),
        log=dataclasses.replace(config.log, max_duration_s=4.0),
    )
    folder = tmp_path / "rotated"
    folder.mkdir()
    Service(config, VirtualClock(), log_path=folder / "run.mcap").run()
    pieces = sorted(folder.glob("*.mcap"))
    assert len(pieces) >= 3
    summary = replay([folder], tmp_path / "out")
    _assert_bit_exact(summary)
    assert summary["log"]["ticks"] == round(SIM_SECONDS * 50)
    assert len(summary["log"]["files"]) == len(pieces)


def test_a_log_of_another_version_names_it_and_still_replays(sim_log: Path, tmp_path: Path) -> None:
    old = tmp_path / "old.mcap"

    def older(topic: str, tick: int, message: dict[str, Any]) -> dict[str, Any]:
        if topic == "/nfdrive/run":
            message["nfdrive_version"] = "0.0.1"
        return message

    _rewrite(sim_log, old, older)
    summary = replay([old], tmp_path / "out")
    assert summary["log"]["nfdrive_version"] == "0.0.1"
    assert "written by nfdrive 0.0.1" in summary["version_note"]
    assert summary["tolerance"] > 0.0
    assert summary["agrees"] is True


def test_a_what_if_reports_where_and_how_much_the_commands_differ(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "gain"
    args = ["replay", str(sim_log), "--set", "controller.target_gain=1.0", "--out", str(out)]
    assert main([*args, "--json"]) == EXIT_OK
    summary = json.loads(capsys.readouterr().out)
    assert summary == json.loads((out / "replay.json").read_text())
    assert summary["changes"] == ["controller.target_gain=1.0"]
    assert "open loop" in summary["open_loop"]
    assert summary["first_divergence"]["tick"] == 0
    assert summary["difference"]["linear_mps"]["max_abs"] > 0.01
    assert summary["exact"] is False
    for name in ("replay_path.png", "replay_activation.png", "replay_ribbon.png"):
        assert (out / name).stat().st_size > 10_000
    rows = (out / "difference.csv").read_text().splitlines()
    assert len(rows) == summary["log"]["ticks"] + 1


def test_the_plus_planner_on_a_paper_log(sim_log: Path, tmp_path: Path) -> None:
    summary = replay([sim_log], tmp_path, Edits(planner="plus"))
    assert summary["planner"] == {"logged": "paper", "replayed": "plus"}
    assert summary["changes"] == ["planner=plus"]
    assert summary["log"]["ticks"] == round(SIM_SECONDS * 50)


def test_bad_edits_are_refused_naming_the_key(sim_log: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--set: controller\.target_gain: expected a positive"):
        replay([sim_log], tmp_path, Edits((parse_set("controller.target_gain=-1"),)))
    with pytest.raises(ConfigError, match=r"--set driver\.sim\.seed: only controller"):
        replay([sim_log], tmp_path, Edits((parse_set("driver.sim.seed=3"),)))
    with pytest.raises(ConfigError, match="--planner: expected one of paper, plus"):
        replay([sim_log], tmp_path, Edits(planner="dwa"))
    assert main(["replay", str(sim_log), "--set", "nonsense", "--out", str(tmp_path)]) == (
        EXIT_BAD_INPUT
    )


def test_resim_from_a_tick_hands_over_to_the_edited_controller_in_closed_loop(
    sim_log: Path, tmp_path: Path
) -> None:
    from nfdrive.replay.resim import resimulate

    logged = read_log(sim_log, LogData)
    same = resimulate([sim_log], tmp_path / "same", Edits(), 0)
    again = read_log(tmp_path / "same" / "resim.mcap", LogData)
    # Nothing edited: the simulated world and the controller give the log back, bit for bit.
    assert same["resim"]["reproduces_log_before_from_tick"] is True
    assert np.array_equal(again.x_m, logged.x_m)
    assert np.array_equal(again.linear_mps, logged.linear_mps)
    hand_over = 300
    faster = resimulate(
        [sim_log], tmp_path / "fast", Edits((parse_set("controller.cruise_speed_mps=2.0"),)), 300
    )
    assert faster["resim"]["reproduces_log_before_from_tick"] is True
    assert "closed loop from tick 300" in faster["closed_loop"]
    resim = read_log(tmp_path / "fast" / "resim.mcap", LogData)
    before = logged.tick < hand_over
    assert np.array_equal(resim.x_m[before], logged.x_m[before])
    # From the hand-over the robot slows down to the new 2 m/s cruise speed (the log's is
    # 5 m/s) within its deceleration limit: at most (v - 2) / a seconds, then it stays there.
    robot = load_config().robot
    v0 = float(logged.linear_mps[hand_over])
    ramp = hand_over + int(np.ceil((v0 - 2.0) / robot.max_linear_accel_mps2 * 50)) + 1
    n = min(resim.ticks, logged.ticks)
    assert resim.linear_mps[hand_over + 1] < logged.linear_mps[hand_over + 1]
    assert np.max(resim.linear_mps[ramp:n]) <= 2.0 + 1e-9
    assert np.max(logged.linear_mps[ramp:n]) > 2.5
    assert (tmp_path / "fast" / "resim_path.png").stat().st_size > 10_000


def test_resim_on_the_command_line(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["replay", str(sim_log), "--resim-from", "100", "--planner", "plus"]
    assert main([*args, "--out", str(tmp_path)]) == EXIT_OK
    line = capsys.readouterr().out
    assert "re-simulated (closed loop) with planner=plus from tick 100 (as logged before it)" in (
        line
    )
    assert json.loads((tmp_path / "replay.json").read_text())["resim"]["from_tick"] == 100
    assert main([*args[:2], "--resim-from", "999999", "--out", str(tmp_path)]) == EXIT_BAD_INPUT


def test_resim_is_refused_for_a_real_time_log(
    daemon_logs: tuple[Path, Path], tmp_path: Path
) -> None:
    from nfdrive.replay.resim import resimulate

    with pytest.raises(ConfigError, match="needs a log of nfdrive sim"):
        resimulate([daemon_logs[0]], tmp_path, Edits(), 10)


ARM_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "arm_fig8.toml"


def test_an_arm_log_replays_bit_exact_from_the_simulator_and_in_real_time(
    tmp_path: Path,
) -> None:
    from nfdrive.runtime.config import load_any_config

    from .daemon_helpers import Process

    config = load_any_config(ARM_CONFIG)
    sim = tmp_path / "arm_sim.mcap"
    Service(config, VirtualClock(), log_path=sim).run()
    live = tmp_path / "arm_live.mcap"
    process = Process(
        ["run", str(ARM_CONFIG), "--log", str(live), "--duration", "2"], tmp_path / "a"
    )
    try:
        process.wait(60.0)
    finally:
        process.end()
    for log, clock in ((sim, "virtual"), (live, "realtime")):
        _assert_replayable_and_valid(log)
        summary = replay([log], tmp_path / clock)
        assert summary["log"]["kind"] == "arm"
        assert summary["log"]["clock"] == clock
        assert summary["log"]["ticks"] > 50
        _assert_bit_exact(summary)
    edited = replay([sim], tmp_path / "edit", Edits((parse_set("controller.virtual_step_m=0.02"),)))
    assert edited["first_divergence"] is not None
    assert edited["difference"]["joint_command_rad"]["max_abs"] > 0.0
    with pytest.raises(ConfigError, match="--planner: an arm log has one controller"):
        replay([sim], tmp_path / "p", Edits(planner="plus"))


def test_a_stale_scan_fault_replays_bit_exact_and_the_replayed_filter_names_it(
    tmp_path: Path,
) -> None:
    from .test_service import REPO, StaleScanDriver, indoor

    config = indoor(REPO / "configs" / "arenas" / "clutter.toml")
    log = tmp_path / "stale.mcap"
    driver = StaleScanDriver(config.driver_options, config.robot)
    Service(config, VirtualClock(), log_path=log, driver=driver).run()
    summary = replay([log], tmp_path / "out")
    _assert_bit_exact(summary)
    data = read_log(log, LogData)
    first_fault = next(i for i, mode in enumerate(data.mode) if mode.value == "fault")
    # The replayed safety filter judged the recorded scan age as the service did.
    assert "stale scan" in summary["replay_faults"][str(int(data.tick[first_fault]))]


def test_a_failed_read_and_a_driver_restart_replay_bit_exact(tmp_path: Path) -> None:
    """Real time, in the process: the driver fails (no observation: the service records its
    last tick again), cmd/reset starts it again (the controller is reset), cmd/resume moves on."""
    import threading
    import time

    from nfdrive.io.messages import Lifecycle
    from nfdrive.runtime.clock import MonotonicClock

    from .test_service import REPO, FlakyDriver, indoor

    config = indoor(REPO / "configs" / "arenas" / "target_behind_obstacle.toml")
    FlakyDriver.failed_once = False
    log = tmp_path / "flaky.mcap"
    service = Service(
        config,
        MonotonicClock(),
        log_path=log,
        driver=FlakyDriver(config.driver_options, config.robot),
    )
    runner = threading.Thread(target=lambda: service.run(30.0, hold_at_goal=False))
    runner.start()
    try:
        wait_for(lambda: service.state is Lifecycle.FAULT, 20.0, "the fault")
        time.sleep(0.2)
        ok, reply = service.desk.handle("cmd/reset", None)
        assert ok, reply
        time.sleep(0.3)
        ok, reply = service.desk.handle("cmd/resume", None)
        assert ok, reply
    finally:
        runner.join(timeout=60.0)
    _assert_replayable_and_valid(log)
    data = read_log(log, LogData)
    assert not data.observed.all()
    assert "driver_restarted" in {event.kind for event in data.events}
    summary = replay([log], tmp_path / "out")
    _assert_bit_exact(summary)
    assert summary["modes"]["logged"]["fault"] > 0


def test_an_arm_run_with_operator_commands_replays_bit_exact(tmp_path: Path) -> None:
    """Real time, in the process: the arm of issue 15 takes cmd/goal, params (set), cmd/stop,
    cmd/resume, cmd/estop and cmd/reset; the log carries each tick's goal and the events, and
    the replay gives back every command, activation and mode."""
    import threading
    import time

    from nfdrive.kinematics import forward_kinematics
    from nfdrive.runtime.clock import MonotonicClock
    from nfdrive.runtime.config import parse_config
    from nfdrive.sim.arm import FIGURE8

    start = forward_kinematics(FIGURE8.arm_model, FIGURE8.start_rad).position_m
    x, y, z = (float(v) for v in start)
    text = ARM_CONFIG.read_text() + (
        f"\n[goal]\nx_m = {x!r}\ny_m = {y!r}\nz_m = {z!r}\ntolerance_m = 0.01\n"
    )
    config = parse_config(text, name="arm.toml", base_dir=tmp_path)
    log = tmp_path / "arm_operated.mcap"
    service = Service(config, MonotonicClock(), log_path=log)
    # Held at the start's goal (reached at once) until the operator gives fig. 8's.
    runner = threading.Thread(target=lambda: service.run(30.0, hold_at_goal=True))
    runner.start()

    def send(name: str, payload: dict[str, Any] | None = None) -> None:
        ok, reply = service.desk.handle(name, None if payload is None else orjson.dumps(payload))
        assert ok, reply

    try:
        wait_for(lambda: service.last is not None, 20.0, "the first tick")
        goal = FIGURE8.goal_m
        send("cmd/goal", {"x_m": goal[0], "y_m": goal[1], "z_m": goal[2], "tolerance_m": 0.01})
        time.sleep(0.5)
        send("params", {"set": {"cruise_speed_mps": 0.1}})
        time.sleep(0.3)
        send("cmd/stop")
        time.sleep(0.3)
        send("cmd/resume")
        time.sleep(0.3)
        send("cmd/estop")
        time.sleep(0.2)
        send("cmd/reset")
        send("cmd/resume")
        time.sleep(0.5)
        service.request_stop()
    finally:
        runner.join(timeout=60.0)
    _assert_replayable_and_valid(log)
    data = read_log(log, ArmLogData)
    assert {"goal", "params", "stop", "resume", "estop", "reset"} <= {e.kind for e in data.events}
    assert len({tuple(row) for row in data.goal_m}) == 2  # the start's goal, then fig. 8's
    summary = replay([log], tmp_path / "out")
    _assert_bit_exact(summary)
    modes = summary["modes"]["logged"]
    assert modes["stopped"] > 0
    assert modes["estop"] > 0


def test_a_log_that_starts_idle_then_gets_a_goal_replays_bit_exact(tmp_path: Path) -> None:
    """A run without a goal holds idle, then drives to the goal that comes: its log is valid
    in every channel (mode ``idle`` included) and replays tick for tick, the idle ticks as
    the stops they were."""
    from .test_service import GoallessSimDriver

    config = load_config()  # the embedded default: the paper's arena
    log = tmp_path / "idle_then_goal.mcap"

    def on_status(status: object) -> None:
        del status
        if service.goal is None and service.last.tick >= 50:  # a second idle at 50 Hz
            payload = b'{"x_m": 20.0, "y_m": 5.0, "tolerance_m": 1.0}'
            service.desk.submit("cmd/goal", payload, lambda ok, message: None)

    service_cfg = dataclasses.replace(config.service, status_period_s=0.1)
    config = dataclasses.replace(config, service=service_cfg)
    driver = GoallessSimDriver(config.driver_options, config.robot)
    service = Service(config, VirtualClock(), driver=driver, log_path=log, on_status=on_status)
    result = service.run(duration_s=SIM_SECONDS)
    assert result.reached, result
    data = read_log(log, LogData)
    modes = [str(m) for m in data.mode]
    assert modes[0] == "idle"
    assert "moving" in modes
    _assert_replayable_and_valid(log)
    _assert_bit_exact(replay([log], tmp_path / "out"))
