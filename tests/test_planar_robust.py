"""The scan filter and the recovery as the product's config: ``[scan_filter]`` and
``[recovery]`` of a mobile base, off unless present, refused naming the key when wrong, and the
daemon's controller wrapped in them (the same construction as ``bench nav``'s suffixes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from nfdrive.control.planar_plus import PlanarPlusController
from nfdrive.control.recovery import RecoveringController, RecoveryParams
from nfdrive.control.scan_filter import ScanFilteringController
from nfdrive.errors import ConfigError
from nfdrive.io.mcap_read import read_log
from nfdrive.io.planar.log import LogData
from nfdrive.kinds.planar import PlanarConfig, config_controller
from nfdrive.navbench.runner import make_controller
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config, parse_config, with_driver_options
from nfdrive.runtime.service import Outcome, Service

REPO = Path(__file__).resolve().parents[1]
JACKAL = REPO / "configs" / "jackal_plus.toml"

#: A dead end 1.6 m wide, open behind the robot, the goal beyond its closed end: the field's
#: peak collapses in front of the end wall (the goal is straight through it), and only a way
#: out (turning to see the opening with a 270-degree lidar, backing out) reaches the goal.
POCKET = """
name = "pocket"
[start]
x_m = 0.0
y_m = 0.0
yaw_rad = 0.0
[goal]
x_m = 5.0
y_m = 0.0
tolerance_m = 0.3
[[polygon]]
points = [[-1.0, 0.8], [2.2, 0.8], [2.2, 1.0], [-1.0, 1.0]]
[[polygon]]
points = [[-1.0, -0.8], [2.2, -0.8], [2.2, -1.0], [-1.0, -1.0]]
[[polygon]]
points = [[2.0, -1.0], [2.2, -1.0], [2.2, 1.0], [2.0, 1.0]]
"""


def _pocket_config(tmp_path: Path) -> PlanarConfig:
    """configs/jackal_plus.toml (the tuned variant) in the pocket, without range noise (the
    run is the same on any machine)."""
    arena = tmp_path / "pocket.toml"
    arena.write_text(POCKET)
    return with_driver_options(load_config(JACKAL), arena=arena, noise_std_m=0.0)


def test_jackal_plus_carries_the_benchmarks_tuned_variant() -> None:
    config = load_config(JACKAL)
    assert config.plus is not None
    assert config.plus.narrow_margin_m == 0.03
    assert config.scan_filter is not None
    assert config.scan_filter.median_beams == 2
    assert config.recovery == RecoveryParams()
    # The daemon's controller is what `bench nav --planner` builds for the same variant.
    controller: Any = config_controller(config)
    bench = make_controller(
        "plus:narrow_margin_m=0.03+filter:median_beams=2+recover",
        config,
        config.controller.cruise_speed_mps,
    )
    for built in (controller, bench):
        assert isinstance(built, RecoveringController)
        assert isinstance(built.inner, ScanFilteringController)
        assert isinstance(built.inner.inner, PlanarPlusController)
        assert built.inner.filter == config.scan_filter
        assert built.recovery == config.recovery
    assert controller.inner.inner.plus == bench.inner.inner.plus


def test_without_the_tables_the_controller_is_the_bare_one() -> None:
    config = load_config(JACKAL)
    bare = dataclasses.replace(config, scan_filter=None, recovery=None)
    assert isinstance(config_controller(bare), PlanarPlusController)
    assert load_config().scan_filter is None
    assert load_config().recovery is None


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("[recovery]\nmax_atempts = 2\n", "recovery.max_atempts"),
        ("[recovery]\nmax_attempts = -1\n", "recovery.max_attempts"),
        ("[scan_filter]\nmedian_beams = 11\n", "scan_filter.median_beams"),
        ("[scan_filter]\nbody_factor = 'x'\n", "scan_filter.body_factor"),
    ],
)
def test_a_bad_key_is_refused_naming_it(table: str, message: str) -> None:
    text = JACKAL.read_text().replace("[scan_filter]\nmedian_beams = 2\n", "")
    text = text.replace("[recovery]\n", "") + table
    with pytest.raises(ConfigError, match=f"jackal.toml: {message}"):
        parse_config(text, name="jackal.toml", base_dir=JACKAL.parent)


def test_the_daemon_recovers_from_a_dead_end_and_reaches_the_goal(tmp_path: Path) -> None:
    config = _pocket_config(tmp_path)
    log = tmp_path / "pocket.mcap"
    console: list[str] = []
    result = Service(
        config, VirtualClock(), log_path=log, on_event=lambda e: console.append(e.detail)
    ).run()
    assert result.outcome is Outcome.REACHED
    assert result.min_clearance_m > 0.0
    recovering = [d for d in console if d.startswith("recovering: ")]
    assert recovering
    assert recovering[0] == "recovering: rotate (attempt 1 of 4)"
    data = read_log(log, LogData)
    assert [e.detail for e in data.events if e.kind == "recovery"] == recovering
    # Without [recovery] the same run ends where the old controller did: stopped for good.
    bare = dataclasses.replace(config, recovery=None)
    stopped = Service(bare, VirtualClock()).run()
    assert stopped.outcome is Outcome.STOPPED


def test_after_its_last_attempt_the_daemon_stops_and_says_why(tmp_path: Path) -> None:
    config = dataclasses.replace(_pocket_config(tmp_path), recovery=RecoveryParams(max_attempts=1))
    log = tmp_path / "pocket.mcap"
    result = Service(config, VirtualClock(), log_path=log).run()
    assert result.outcome is Outcome.STOPPED
    events = [(e.kind, e.detail) for e in read_log(log, LogData).events]
    why = "peak collapsed after 1 recovery attempts (rotate)"
    assert ("recovery", "recovering: rotate (attempt 1 of 4)") not in events
    assert ("recovery", "recovering: rotate (attempt 1 of 1)") in events
    assert ("recovery", f"stopped: {why}") in events
    assert ("outcome_stopped", f"no free direction: {why}") in events


def test_a_log_of_the_recovering_daemon_replays_bit_exact(tmp_path: Path) -> None:
    """Replay builds the controller the log's config describes, wrappers included: a run that
    filtered its scans and recovered from the dead end replays tick for tick (a replay of the
    bare ``plus`` controller diverges where the first recovery turned the robot)."""
    from nfdrive.replay.run import replay

    log = tmp_path / "pocket.mcap"
    assert Service(_pocket_config(tmp_path), VirtualClock(), log_path=log).run().reached
    summary = replay([log], tmp_path / "out")
    assert summary["first_divergence"] is None, summary["first_divergence"]
    assert summary["exact"] is True
    assert summary["modes"]["ticks_differing"] == 0


def test_cmd_params_reaches_the_controller_inside_the_wrappers() -> None:
    """``cmd/params`` sets ``controller.params`` on whatever the kind built: through the
    recovery and the filter, the planner itself takes the new values."""
    controller: Any = config_controller(load_config(JACKAL))
    changed = dataclasses.replace(controller.params, cruise_speed_mps=0.25)
    controller.params = changed
    inner = controller
    while not isinstance(inner, PlanarPlusController):
        inner = inner.inner
    assert inner.params is changed
