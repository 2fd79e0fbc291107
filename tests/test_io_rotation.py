"""A log split by size or duration: every piece is a whole MCAP file that reads on its own, and
no tick is lost or written twice across a split."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from nfdrive.io.mcap_log import McapRecorder, piece_path
from nfdrive.io.mcap_read import read_log
from nfdrive.io.messages import EventRecord
from nfdrive.io.planar.log import LogData, PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks
from tests.foxglove_helpers import assert_every_channel_valid, log_channels


def _pieces_read_back(paths: list[str]) -> list[LogData]:
    logs = []
    for path in paths:
        with open(path, "rb") as stream:  # a whole file: summary and footer
            assert make_reader(stream).get_summary() is not None
        log = read_log(path, LogData)
        assert not log.recovered
        logs.append(log)
    return logs


@pytest.mark.parametrize(
    ("limits", "at_least"),
    [({"max_bytes": 64 * 1024}, 3), ({"max_duration_s": 0.5}, 4)],
    ids=["by-size", "by-duration"],
)
def test_split_log_keeps_every_tick_exactly_once(
    tmp_path: Path, limits: dict[str, float], at_least: int
) -> None:
    header = synthetic_header()  # 100 Hz: 250 ticks are 2.5 s
    ticks = list(synthetic_ticks(header, 250))
    path = tmp_path / "run.mcap"
    with McapRecorder(
        path,
        PlanarLayout(header),
        block_when_full=True,
        chunk_size=16 * 1024,
        **limits,  # type: ignore[arg-type]
    ) as recorder:
        for tick in ticks:
            recorder.record(tick)
            if tick.tick == 120:
                recorder.event(EventRecord(tick.stamp_ns, "goal", "new goal"))

    paths = recorder.paths
    assert len(paths) >= at_least
    assert paths[:2] == [str(path), piece_path(str(path), 1)]
    assert paths[1].endswith("run.1.mcap")
    logs = _pieces_read_back(paths)
    assert all(log.ticks > 0 for log in logs)
    read = np.concatenate([log.tick for log in logs])
    np.testing.assert_array_equal(read, [t.tick for t in ticks])  # in order, none lost or twice
    np.testing.assert_array_equal(
        np.concatenate([log.activation for log in logs]), np.stack([t.activation for t in ticks])
    )
    assert [e.kind for log in logs for e in log.events] == ["goal"]
    for log in logs:  # each piece starts with the run's header
        np.testing.assert_array_equal(log.header.directions_rad, header.directions_rad)
    if "max_duration_s" in limits:
        for log in logs:
            assert (log.stamp_ns[-1] - log.stamp_ns[0]) / 1e9 < limits["max_duration_s"]
    for piece in paths:
        assert_every_channel_valid(log_channels(Path(piece)))


def test_no_limit_writes_one_file(tmp_path: Path) -> None:
    header = synthetic_header()
    path = tmp_path / "run.mcap"
    with McapRecorder(path, PlanarLayout(header), block_when_full=True) as recorder:
        for tick in synthetic_ticks(header, 50):
            recorder.record(tick)
    assert recorder.paths == [str(path)]
    assert not (tmp_path / "run.1.mcap").exists()
