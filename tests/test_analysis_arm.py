"""``nfdrive analyze`` on arm logs: figs. 7-9 and a summary that tells what the arm did."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import orjson
import pytest

from nfdrive.analysis import (
    ARM_FIGURE_FILES,
    FIGURE_FILES,
    SUMMARY_FILE,
    ArmSummary,
    Summary,
    analyze,
)
from nfdrive.analysis.arm.figures import polar_projection
from nfdrive.cli import main
from nfdrive.io.arm.log import ArmLayout
from nfdrive.io.arm.records import ArmRunHeader, ArmTickRecord
from nfdrive.io.arm.synthetic import BLOCKED_REASON, synthetic_arm_header, synthetic_arm_ticks
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.messages import EventRecord
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks

TICKS = 120
BLOCKED = range(30, 40)
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _write(path: Path, header: ArmRunHeader, ticks: list[ArmTickRecord]) -> None:
    with McapRecorder(
        path, ArmLayout(header), block_when_full=True, chunk_size=16 * 1024
    ) as recorder:
        for tick in ticks:
            recorder.record(tick)
        recorder.event(EventRecord(ticks[BLOCKED.start].stamp_ns, "blocked", BLOCKED_REASON))


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[ArmTickRecord]]:
    header = synthetic_arm_header()
    ticks = list(synthetic_arm_ticks(header, TICKS, blocked=BLOCKED))
    path = tmp_path_factory.mktemp("arm") / "arm.mcap"
    _write(path, header, ticks)
    return path, ticks


def _assert_pngs(folder: Path, names: tuple[str, ...]) -> None:
    for name in names:
        image = folder / name
        assert image.read_bytes()[:8] == _PNG_MAGIC, name
        assert image.stat().st_size > 10_000, name  # something was drawn


def test_analyze_draws_figs_7_to_9_and_a_correct_summary(
    tmp_path: Path, run: tuple[Path, list[ArmTickRecord]]
) -> None:
    path, ticks = run
    out = tmp_path / "figures"

    summary = analyze(path, out)

    assert isinstance(summary, ArmSummary)
    _assert_pngs(out, ARM_FIGURE_FILES)
    assert not any((out / name).exists() for name in FIGURE_FILES)
    flange = np.array([tick.points_m[-1] for tick in ticks])
    first_reached = next(t for t in ticks if t.mode == "reached")
    written = orjson.loads((out / SUMMARY_FILE).read_bytes())
    assert written == orjson.loads(summary.to_json())
    assert written["kind"] == "arm"
    assert written["ticks"] == TICKS
    assert written["reached"] is True
    assert written["time_s"] == pytest.approx(first_reached.stamp_ns / 1e9)
    assert written["duration_s"] == pytest.approx((TICKS - 1) / 100.0)
    assert written["path_length_m"] == pytest.approx(
        float(np.linalg.norm(np.diff(flange, axis=0), axis=1).sum())
    )
    assert written["final_distance_to_goal_m"] == pytest.approx(0.0, abs=1e-12)
    assert written["min_clearance_m"] == pytest.approx(min(t.min_clearance_m for t in ticks))
    assert written["min_clearance_m"] > 0.0
    assert written["collided"] is False
    assert written["stops"] == [
        {
            "tick": BLOCKED.start,
            "time_s": pytest.approx(BLOCKED.start / 100.0),
            "mode": "blocked",
            "reason": BLOCKED_REASON,
        }
    ]
    assert written["events"] == [
        {
            "time_s": pytest.approx(BLOCKED.start / 100.0),
            "kind": "blocked",
            "detail": BLOCKED_REASON,
        }
    ]
    assert written["loop"]["mean_ms"] == pytest.approx(10.0)
    assert written["loop"]["overruns"] == 0
    assert written["missing_ticks"] == 0
    assert written["recovered"] is False


def test_fig_9_at_chosen_ticks_and_a_tick_not_in_the_log(
    tmp_path: Path, run: tuple[Path, list[ArmTickRecord]]
) -> None:
    path, _ = run

    analyze(path, tmp_path / "chosen", ticks=[0, BLOCKED.start, TICKS - 1])

    _assert_pngs(tmp_path / "chosen", ARM_FIGURE_FILES)
    with pytest.raises(ValueError, match=r"ticks \[5000\] are not in the log"):
        analyze(path, tmp_path / "bad", ticks=[0, 5000])
    assert not (tmp_path / "bad").exists()


def test_cli_analyzes_arm_and_planar_logs(
    tmp_path: Path, run: tuple[Path, list[ArmTickRecord]], capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = run
    assert main(["analyze", str(path), "--out", str(tmp_path / "arm")]) == 0
    assert orjson.loads(capsys.readouterr().out)["kind"] == "arm"
    _assert_pngs(tmp_path / "arm", ARM_FIGURE_FILES)

    planar = tmp_path / "planar.mcap"
    header = synthetic_header()
    with McapRecorder(planar, PlanarLayout(header), block_when_full=True) as recorder:
        for tick in synthetic_ticks(header, 50):
            recorder.record(tick)
    assert isinstance(analyze(planar, tmp_path / "planar"), Summary)
    _assert_pngs(tmp_path / "planar", FIGURE_FILES)
    assert not (tmp_path / "planar" / ARM_FIGURE_FILES[0]).exists()


def test_a_killed_arm_log_is_analyzed_as_recovered(
    tmp_path: Path, run: tuple[Path, list[ArmTickRecord]]
) -> None:
    path, _ = run
    killed = tmp_path / "killed.mcap"
    shutil.copy(path, killed)
    with killed.open("r+b") as stream:
        stream.truncate(int(path.stat().st_size * 0.5))

    summary = analyze(killed, tmp_path / "out")

    assert isinstance(summary, ArmSummary)
    assert summary.recovered
    assert 0 < summary.ticks < TICKS
    assert not summary.reached  # the reached ticks were at the end that was lost
    _assert_pngs(tmp_path / "out", ARM_FIGURE_FILES)


def test_projection_puts_north_at_the_centre_and_south_on_the_outer_circle() -> None:
    s = math.sqrt(0.5)
    xy = polar_projection(
        np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [s, 0.0, -s], [0, 0, -1.0]])
    )
    np.testing.assert_allclose(xy[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(xy[1], [1.0, 0.0], atol=1e-12)  # +x to the right
    np.testing.assert_allclose(xy[2], [0.0, 1.0], atol=1e-12)  # +y up
    np.testing.assert_allclose(xy[3], [1.5, 0.0], atol=1e-12)
    assert np.hypot(*xy[4]) == pytest.approx(2.0)
