"""The benchmark runner: results per run, totals, the JSON file, the BARN score."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nfdrive.control import PlanarController
from nfdrive.navbench import aggregate, barn_score, main
from nfdrive.navbench.runner import (
    ArenaRef,
    Case,
    Job,
    default_robot_path,
    resolve_arenas,
    run_job,
    run_jobs,
    subsample,
    totals,
)
from nfdrive.navbench.worlds import generate_arena, write_arena_toml
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service


def test_barn_score_formula() -> None:
    assert barn_score(True, 10.0, 2.0) == pytest.approx(2.0 / 10.0)
    assert barn_score(True, 1.0, 2.0) == pytest.approx(0.5)  # clipped at 2 x optimal
    assert barn_score(True, 100.0, 2.0) == pytest.approx(2.0 / 16.0)  # clipped at 8 x optimal
    assert barn_score(False, 10.0, 2.0) == 0.0
    assert barn_score(True, 10.0, None) == 0.0


def test_aggregate_counts_outcomes() -> None:
    def row(outcome: str, time_s: float, score: float) -> dict[str, object]:
        return {
            "outcome": outcome,
            "success": outcome == "reached",
            "score": score,
            "time_s": time_s,
            "path_length_m": 2.0 * time_s,
            "min_clearance_m": 0.1,
        }

    out = aggregate([row("reached", 10.0, 0.2), row("reached", 20.0, 0.1), row("timeout", 100, 0)])
    assert out["runs"] == 3
    assert out["success"] == pytest.approx(2 / 3)
    assert out["timeout"] == pytest.approx(1 / 3)
    assert out["collision"] == 0.0
    assert out["time_s"] == pytest.approx(15.0)  # successes only
    assert out["score"] == pytest.approx(0.1)


def test_subsample_spreads_over_the_list() -> None:
    refs = [ArenaRef("f.json", i) for i in range(10)]
    assert [r.index for r in subsample(refs, 3)] == [0, 3, 6]
    assert subsample(refs, None) == refs


@pytest.fixture(scope="module")
def tiny_worlds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("worlds")
    for kind, seed in (("door", 0), ("clutter", 1)):
        write_arena_toml(generate_arena(kind, seed), folder / f"{kind}.toml")
    return folder


def test_runner_aggregates_tiny_worlds_in_parallel(tiny_worlds: Path) -> None:
    refs = resolve_arenas(str(tiny_worlds))
    assert len(refs) == 2
    jobs = [
        Job(ref, Case(p, 360.0, 1.0), 0, default_robot_path())
        for p in ("plus", "apf")
        for ref in refs
    ]
    runs = run_jobs(jobs, workers=2)
    assert [(r["planner"], r["arena"]) for r in runs] == [
        ("plus", "gen-clutter-1"),
        ("plus", "gen-door-0"),
        ("apf", "gen-clutter-1"),
        ("apf", "gen-door-0"),
    ]
    summary = totals(runs)
    assert [s["planner"] for s in summary] == ["plus", "apf"]
    for s in summary:
        group = [r for r in runs if r["planner"] == s["planner"]]
        assert s["runs"] == 2
        assert s["success"] == sum(r["success"] for r in group) / 2
        assert s["score"] == pytest.approx(sum(r["score"] for r in group) / 2)
    plus = summary[0]
    assert plus["success"] == 1.0
    assert plus["collision"] == 0.0


def test_main_writes_json_and_logs(tiny_worlds: Path, tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    logs = tmp_path / "logs"
    logs.mkdir()
    arena = str(tiny_worlds / "door.toml")
    code = main(
        [
            arena,
            "--planner",
            "plus",
            "--out",
            str(out),
            "--log-dir",
            str(logs),
            "--jobs",
            "1",
            "--quiet",
            "--speed",
            "1.0",
        ]
    )
    assert code == 0
    document = json.loads(out.read_text())
    assert document["totals"][0]["runs"] == 1
    (run,) = document["runs"]
    assert run["success"] is True
    assert Path(run["log"]).is_file()
    assert Path(run["log"]).stat().st_size > 0


def test_main_rejects_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "missing.toml"), "--quiet"]) == 2
    assert main(["generated:2", "--planner", "astar", "--quiet"]) == 2
    assert "astar" in capsys.readouterr().err


def test_service_keeps_the_paper_controller_by_default() -> None:
    service = Service(load_config(default_robot_path()), VirtualClock())
    assert type(service.controller) is PlanarController


def test_figures_draw_from_results(tmp_path: Path) -> None:
    from nfdrive.navbench.figures import paths, success_by_difficulty

    runs = [
        {
            "arena": "gen-clutter-0",
            "source": "generated:1:0",
            "index": 0,
            "world": world,
            "planner": planner,
            "fov_deg": 270.0,
            "speed_mps": 0.5,
            "success": world % 2 == 0,
            "outcome": "reached" if world % 2 == 0 else "timeout",
            "path": [[0.0, 0.0], [0.0, 1.0]],
        }
        for world in (1, 2, 60, 61)
        for planner in ("paper", "plus")
    ]
    assert success_by_difficulty(runs, tmp_path / "s.png", 0.5).stat().st_size > 0
    assert paths(runs, tmp_path / "p.png", ["gen-clutter-0"], 270.0, 0.5).stat().st_size > 0


def test_a_recovered_run_says_where_each_attempt_started_and_is_drawn(tmp_path: Path) -> None:
    from nfdrive.navbench.figures import recovered_runs
    from tests.test_planar_robust import POCKET

    arena = tmp_path / "pocket.toml"
    arena.write_text(POCKET)
    case = Case("plus+recover", 270.0, 0.5, "ideal")
    run = run_job(Job(ArenaRef(str(arena)), case, 0, default_robot_path(), keep_path=True))
    assert run["outcome"] == "reached"
    attempts = run["recoveries"]
    assert len(attempts) == run["recovery_attempts"] >= 2
    assert [a["manoeuvre"] for a in attempts[:2]] == ["rotate", "back_out"]
    # Each started inside the dead end (x from 0 to the end wall at 2 m, between the side
    # walls at |y| = 0.8 m), where the collapse was, at increasing times.
    for a in attempts:
        assert 0.0 < a["x_m"] < 2.0 - 0.25
        assert abs(a["y_m"]) < 0.8 - 0.25
    assert [a["time_s"] for a in attempts] == sorted(a["time_s"] for a in attempts)
    figure = recovered_runs([run], tmp_path / "r.png", ["pocket"])
    assert figure.stat().st_size > 0
    with pytest.raises(ValueError, match="no run with recovery attempts"):
        recovered_runs([run], tmp_path / "none.png", ["elsewhere"])


def test_planner_suffixes_take_their_parameters() -> None:
    from nfdrive.control.recovery import RecoveringController
    from nfdrive.control.scan_filter import ScanFilteringController
    from nfdrive.navbench.runner import make_controller

    config = load_config(default_robot_path())
    controller = make_controller(
        "plus:memory_s=10+filter:speckle_tolerance_m=0.2+recover:max_attempts=8", config, 0.5
    )
    assert isinstance(controller, RecoveringController)
    assert controller.recovery.max_attempts == 8
    assert isinstance(controller.recovery.max_attempts, int)
    assert isinstance(controller.inner, ScanFilteringController)
    assert controller.inner.filter.speckle_tolerance_m == 0.2
    assert controller.inner.inner.plus.memory_s == 10.0
    # The filter sits inside the recovery whatever the suffixes' order (the service's order).
    swapped = make_controller("plus+recover+filter", config, 0.5)
    assert isinstance(swapped, RecoveringController)
    assert isinstance(swapped.inner, ScanFilteringController)


@pytest.mark.parametrize(
    ("planner", "message"),
    [
        ("plus+recover:tries=3", "planner +recover: 'tries=3': expected KEY=VALUE"),
        ("plus+recover:max_attempts=x", "planner +recover: max_attempts: expected a number"),
        ("plus+filter:body_factor=5", "planner +filter: body_factor"),
        ("plus+wiggle", "planner suffix +wiggle: expected one of filter, recover"),
        ("plus+recover+recover:max_attempts=0", "planner suffix +recover: given twice"),
    ],
)
def test_bad_suffix_parameters_are_refused_by_name(
    planner: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["generated:1", "--planner", planner, "--quiet"]) == 2
    assert message in capsys.readouterr().err
