"""The arm on the service loop: the paper's fig. 8 scene end to end, faults, bad configs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from nfdrive.cli import main
from nfdrive.interfaces import ArmObservation
from nfdrive.io.arm.log import ArmLogData
from nfdrive.kinds.arm import ArmConfig
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_any_config
from nfdrive.runtime.service import Outcome, Service
from nfdrive.sim.arm import SimArmDriver

REPO = Path(__file__).resolve().parents[1]
FIG8 = REPO / "configs" / "arm_fig8.toml"


def fig8() -> ArmConfig:
    config = load_any_config(FIG8)
    assert isinstance(config, ArmConfig)
    return config


def test_nfdrive_sim_reaches_the_fig8_target(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", str(FIG8), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["outcome"] == "reached"
    assert summary["min_clearance_m"] > 0.02  # the margin kept around the links
    assert summary["final_x_m"] == pytest.approx(0.6, abs=0.011)
    assert summary["final_y_m"] == pytest.approx(0.15, abs=0.011)


def test_a_goal_inside_the_obstacle_is_refused(tmp_path: Path) -> None:
    config = dataclasses.replace(
        fig8(),
        driver_options=dataclasses.replace(fig8().driver_options, goal_m=(0.52, -0.18, 0.33)),
    )
    result = Service(config, VirtualClock()).run()
    assert result.outcome is Outcome.STOPPED
    assert result.fault is not None
    assert "obstacle" in result.fault


class FrozenEncoders(SimArmDriver):
    """Joint positions stop updating after half a second (a lost encoder PDO)."""

    def _read(self, now_ns: int) -> ArmObservation:
        obs = super()._read(now_ns)
        if now_ns < 500_000_000:
            self.frozen = obs
            return obs
        return self.frozen


def test_stale_joint_positions_hold_the_arm_and_fault() -> None:
    config = fig8()
    driver = FrozenEncoders(config.driver_options)
    service = Service(config, VirtualClock(), driver=driver)
    result = service.run()
    assert result.outcome is Outcome.FAULT
    assert result.fault is not None
    assert "stale joint positions" in result.fault
    # The last command was to hold where the arm was measured, not to move on.
    assert not driver.collided


def test_bad_arm_configs_name_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = FIG8.read_text()
    cases = {
        "[robot]\nradius_m = 1.0\n": "robot: unknown key",
        "[goal]\nx_m = 0.5\ny_m = 0.1\n": "goal.z_m: missing key",
    }
    for extra, expected in cases.items():
        path = tmp_path / "arm.toml"
        path.write_text(text + "\n" + extra)
        assert main(["check", str(path)]) == 2
        assert expected in capsys.readouterr().err
    path.write_text(text.replace('model = "iiwa14"', 'model = "ur5"'))
    assert main(["sim", str(path)]) == 2
    assert "driver.sim_arm.model: expected one of" in capsys.readouterr().err


def test_arm_log_reads_back_and_draws_the_papers_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from nfdrive.io.mcap_read import read_log

    log = tmp_path / "fig8.mcap"
    assert main(["sim", str(FIG8), "--log", str(log)]) == 0
    data = read_log(log, ArmLogData)
    assert not data.recovered
    assert list(data.tick) == list(range(data.ticks))
    assert data.ticks > 100
    out = tmp_path / "figs"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    for name in ("fig7_sphere.png", "fig8_sequence.png", "fig9_field.png"):
        assert (out / name).stat().st_size > 10_000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reached"] is True
    assert summary["kind"] == "arm"
    capsys.readouterr()
