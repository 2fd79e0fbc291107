"""``nfdrive bench nav`` under realism profiles, and on a Dask cluster on loopback."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nfdrive.interfaces import Goal2D, Pose2D, RobotSpec, VelocityCommand
from nfdrive.navbench import distributed as navdist
from nfdrive.navbench import main
from nfdrive.navbench.runner import NEAR_M, TracingDriver
from nfdrive.navbench.worlds import generate_arena, write_arena_toml
from nfdrive.sim.arena import Arena
from nfdrive.sim.driver import SimConfig
from nfdrive.sim.world import World

ROBOT = RobotSpec(
    radius_m=0.25,
    max_linear_mps=1.0,
    max_angular_radps=2.0,
    max_linear_accel_mps2=2.0,
    max_angular_accel_radps2=4.0,
)
#: Keys of a results document that depend on where and how fast it ran, not on the runs.
_MACHINE_KEYS = {"wall_time_s", "workers", "scheduler"}


@pytest.fixture(scope="module")
def door(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("realism") / "door.toml"
    write_arena_toml(generate_arena("door", 0), path)
    return path


def _bench(tmp_path: Path, name: str, *args: str) -> dict[str, Any]:
    out = tmp_path / f"{name}.json"
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    document: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    return document


def test_profiles_run_side_by_side_and_report_the_truth(door: Path, tmp_path: Path) -> None:
    document = _bench(
        tmp_path,
        "profiles",
        str(door),
        "--planner",
        "plus+filter",
        "--realism",
        "ideal,lidar,robot",
    )
    ideal, lidar, robot = document["runs"]
    assert [r["realism"] for r in document["runs"]] == ["ideal", "lidar", "robot"]
    assert [t["realism"] for t in document["totals"]] == ["ideal", "lidar", "robot"]
    # An easy door world: with its scans filtered, plus gets through a lying lidar and a
    # drifting, lagging base too, without contact (judged on the true pose).
    for run in (ideal, lidar, robot):
        assert run["outcome"] == "reached"
        assert run["min_clearance_m"] > 0.0
        assert run["near_time_s"] >= 0.0
        # Success needs the true pose at the goal, not only the estimate.
        assert run["success"] is (run["true_goal_distance_m"] <= 0.5)
    assert ideal["success"] is True
    assert lidar["success"] is True
    assert robot["time_s"] != ideal["time_s"]  # the profile changed the run


def test_an_unknown_profile_is_refused(door: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(door), "--realism", "ideal,perfect", "--quiet"]) == 2
    assert "--realism: 'perfect': expected one of ideal, lidar, robot" in capsys.readouterr().err


def test_time_near_an_obstacle_is_counted_on_the_true_pose() -> None:
    wall = Arena(
        name="wall",
        world=World(segments=np.array([[2.0, -3.0, 2.0, 3.0]])),
        start=Pose2D(0.0, 0.0, 0.0),
        goal=Goal2D(5.0, 0.0, 0.3),
        source=Path("wall.toml"),
    )
    config = SimConfig(arena=Path("wall.toml"))
    with TracingDriver(config, ROBOT, arena=wall) as driver:
        driver.configure()
        driver.activate()
        driver.read(0)
        # Stop 3 cm from the wall: 1.72 m in 1.72 s, then stand for 2 s.
        driver.write(VelocityCommand(1.0, 0.0))
        driver.read(1_720_000_000)
        driver.write(VelocityCommand.zero())
        for k in range(1, 21):
            driver.read(1_720_000_000 + k * 100_000_000)
    assert driver.min_clearance_m == pytest.approx(0.03)
    assert driver.min_clearance_m < NEAR_M
    assert driver.near_time_s == pytest.approx(2.0)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_dask_cluster_on_loopback_gives_the_local_results(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    arenas = "generated:2:5"
    common = [arenas, "--planner", "plus", "--realism", "robot", "--speed", "1.0"]
    local = _bench(tmp_path, "local", *common, "--jobs", "1")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        remote = _bench(tmp_path, "remote", *common, "--scheduler", cluster.scheduler_address)
    assert remote["scheduler"] == cluster.scheduler_address
    assert remote["workers"] == 2
    assert local.keys() == remote.keys()

    def runs_only(document: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in document.items() if k not in _MACHINE_KEYS}
        out["runs"] = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in out["runs"]]
        return out

    assert runs_only(remote) == runs_only(local)
    assert len(local["runs"]) == 2


def test_an_unreachable_scheduler_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("distributed")
    monkeypatch.setattr(navdist, "CONNECT_TIMEOUT_S", 1.0)
    # Port 9 (discard) on loopback: nothing listens there on these machines.
    code = main(["generated:1", "--scheduler", "tcp://127.0.0.1:9", "--quiet"])
    assert code == 2
    assert "--scheduler: tcp://127.0.0.1:9: cannot reach the scheduler" in capsys.readouterr().err


def test_totals_count_success_on_the_true_pose_and_reached_apart() -> None:
    from nfdrive.navbench import aggregate

    def row(success: bool) -> dict[str, object]:
        # Both reached the goal by the controller's estimate; one was truly there.
        return {
            "outcome": "reached",
            "success": success,
            "score": 0.2 if success else 0.0,
            "time_s": 20.0,
            "path_length_m": 10.0,
            "min_clearance_m": 0.1,
            "near_time_s": 0.0,
        }

    out = aggregate([row(True), row(False)])
    assert out["success"] == 0.5
    assert out["reached"] == 1.0
    assert out["time_s"] == 20.0  # over the true successes


def test_the_run_is_judged_on_the_true_pose_as_barn_judges_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An open 10 m drive to a goal of 1 m, as BARN's, with odometry that over-reads the
    distance by 2 % and drifts in heading (part 1's levels): the controller, stopping at the
    edge of the circle by its estimate, used to stop outside it by the truth (0 of 30 BARN
    worlds). The judge ends the run when the truth enters the circle, and the controller aims
    deeper in: the run succeeds, truly within 1 m."""
    from nfdrive.sim import realism

    drifting = realism.RealismProfile(
        0.0,
        realism.RealismConfig(
            odometry=realism.OdometryErrors(
                scale_error=0.02, yaw_drift_rad_per_m=0.005, yaw_bias_radps=0.002
            )
        ),
    )
    monkeypatch.setitem(realism.PROFILES, "drifting", drifting)
    open_field = Arena(
        name="open",
        world=World(segments=np.array([[-3.0, -1.0, -3.0, 14.0], [3.0, -1.0, 3.0, 14.0]])),
        start=Pose2D(0.0, 0.0, np.pi / 2),
        goal=Goal2D(0.0, 10.0, 1.0),
        source=Path("open.toml"),
    )
    path = write_arena_toml(open_field, tmp_path / "open.toml")
    document = _bench(tmp_path, "open", str(path), "--planner", "plus", "--realism", "drifting")
    (run,) = document["runs"]
    assert run["outcome"] == "reached"
    assert run["true_goal_distance_m"] <= 1.0
    assert run["success"] is True
