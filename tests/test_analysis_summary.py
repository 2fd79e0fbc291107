"""analyze() draws the four figures and reports the right numbers about a known run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from nfdrive.analysis import FIGURE_FILES, SUMMARY_FILE, Summary, analyze
from nfdrive.interfaces import Pose2D, RangeScan
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.records import TickRecord
from nfdrive.io.planar.schemas import Mode
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks

PERIOD_NS = 10_000_000
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _known_run() -> list[TickRecord]:
    """200 ticks along y = 0 from x = 0 to 3 m; collapsed twice, reached at tick 150."""
    header = synthetic_header()
    xs = np.linspace(0.0, 3.0, 200)
    out = []
    for tick in synthetic_ticks(header, 200):
        i = tick.tick
        mode = Mode.MOVING
        if 50 <= i < 60 or 80 <= i < 85:
            mode = Mode.COLLAPSED
        if i >= 150:
            mode = Mode.REACHED
        period = 0 if i == 0 else (25_000_000 if i == 100 else PERIOD_NS)
        scan = tick.scan
        if i == 120:
            ranges = np.full_like(scan.ranges_m, np.inf)
            ranges[10] = 0.45
            scan = RangeScan(scan.stamp_ns, scan.angles_rad, ranges, scan.range_max_m)
        out.append(
            dataclasses.replace(
                tick,
                pose=Pose2D(float(xs[i]), 0.0, 0.0),
                mode=mode,
                scan=scan,
                period_ns=period,
                overruns=1 if i >= 100 else 0,
            )
        )
    return out


def _write(path: Path) -> None:
    header = synthetic_header()
    with McapRecorder(
        path, PlanarLayout(header), block_when_full=True, chunk_size=32 * 1024
    ) as recorder:
        for tick in _known_run():
            recorder.record(tick)


def test_analyze_writes_figures_and_a_correct_summary(tmp_path: Path) -> None:
    log = tmp_path / "known.mcap"
    _write(log)
    out = tmp_path / "analysis"

    summary = analyze(log, out)
    assert isinstance(summary, Summary)

    for name in FIGURE_FILES:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    assert json.loads((out / SUMMARY_FILE).read_text()) == json.loads(summary.to_json())
    assert summary.ticks == 200
    assert not summary.recovered
    assert summary.path_length_m == pytest.approx(3.0, abs=1e-12)
    assert summary.reached
    assert summary.time_s == pytest.approx(1.5)
    assert summary.min_clearance_m == pytest.approx(0.45 - 0.2)
    assert not summary.collided
    assert [(s.tick, s.mode) for s in summary.stops] == [
        (50, Mode.COLLAPSED),
        (80, Mode.COLLAPSED),
    ]
    assert summary.stops[0].time_s == pytest.approx(0.5)
    assert summary.loop is not None
    assert summary.loop.median_ms == pytest.approx(10.0)
    assert summary.loop.max_ms == pytest.approx(25.0)
    assert summary.loop.overruns == 1
    assert summary.missing_ticks == 0


def test_analyze_works_on_a_recovered_log(tmp_path: Path) -> None:
    log = tmp_path / "known.mcap"
    _write(log)
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])

    summary = analyze(cut, tmp_path / "analysis")

    assert isinstance(summary, Summary)
    assert summary.recovered
    assert 0 < summary.ticks < 200
    assert json.loads((tmp_path / "analysis" / SUMMARY_FILE).read_text())["recovered"] is True
    for name in FIGURE_FILES:
        assert (tmp_path / "analysis" / name).stat().st_size > 0
