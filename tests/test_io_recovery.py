"""Logs cut short (writer killed) are read up to the damage and can be rewritten as valid files;
garbage is refused with an error that names the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import Writer

from nfdrive.errors import LogError
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.mcap_read import read_log, recover_log
from nfdrive.io.planar.log import LogData, PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks
from tests.foxglove_helpers import log_channels


def _finished_log(path: Path, count: int = 300) -> None:
    header = synthetic_header()
    with McapRecorder(
        path, PlanarLayout(header), block_when_full=True, chunk_size=16 * 1024
    ) as recorder:
        for tick in synthetic_ticks(header, count):
            recorder.record(tick)


def _assert_prefix_of_synthetic(ticks: np.ndarray, activation: np.ndarray) -> None:
    expected = list(synthetic_ticks(synthetic_header(), len(ticks)))
    np.testing.assert_array_equal(ticks, np.arange(len(ticks)))
    np.testing.assert_array_equal(activation, np.stack([t.activation for t in expected]))


def test_truncated_log_is_read_up_to_the_damage(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _finished_log(full)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])

    log = read_log(cut, LogData)

    assert log.recovered
    assert 0 < log.ticks < 300
    _assert_prefix_of_synthetic(log.tick, log.activation)


def test_recover_log_writes_a_valid_file(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _finished_log(full)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    fixed = tmp_path / "fixed.mcap"

    report = recover_log(cut, fixed)

    assert report.damaged_end
    with fixed.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    log = read_log(fixed, LogData)
    assert not log.recovered
    assert report.messages_per_topic["/nfdrive/state"] == log.ticks
    assert report.messages_per_topic["/nfdrive/run"] == 1
    _assert_prefix_of_synthetic(log.tick, log.activation)


def test_recover_log_of_an_intact_file_copies_everything(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _finished_log(full, count=50)
    report = recover_log(full, tmp_path / "copy.mcap")
    assert not report.damaged_end
    assert report.messages_per_topic["/nfdrive/field"] == 50
    # Every message of every channel, the ones written at the view's rate too.
    assert report.messages_per_topic == {
        topic: len(messages) for topic, messages in log_channels(full).messages.items()
    }


_CHILD = textwrap.dedent(
    """
    import sys, time
    from nfdrive.io.mcap_log import McapRecorder
    from nfdrive.io.planar.log import PlanarLayout
    from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks
    header = synthetic_header()
    layout = PlanarLayout(header)
    recorder = McapRecorder(
        sys.argv[1],
        layout,
        block_when_full=True,
        chunk_size=16 * 1024,
        on_caller_thread=sys.argv[2] == "caller",
    )
    for tick in synthetic_ticks(header, 300):
        recorder.record(tick)
    while recorder.stats.ticks_written < 300:
        time.sleep(0.01)
    print("READY", flush=True)
    time.sleep(60)
    """
)


@pytest.mark.parametrize("writer", ["thread", "caller"])
def test_sigkilled_writer_leaves_a_recoverable_log(tmp_path: Path, writer: str) -> None:
    # "caller": written on the recording thread (the virtual clock's recorder), no writer thread.
    path = tmp_path / "killed.mcap"
    with subprocess.Popen(
        [sys.executable, "-c", _CHILD, os.fspath(path), writer], stdout=subprocess.PIPE, text=True
    ) as child:
        try:
            assert child.stdout is not None
            assert child.stdout.readline().strip() == "READY"
        finally:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    with path.open("rb") as stream, pytest.raises(McapError):
        make_reader(stream).get_summary()  # no footer, no summary: mcap cannot open it

    log = read_log(path, LogData)

    assert log.recovered
    # At most the chunk in progress (16 KiB, a few ticks) is lost.
    assert 250 < log.ticks <= 300
    _assert_prefix_of_synthetic(log.tick, log.activation)
    report = recover_log(path, tmp_path / "fixed.mcap")
    assert report.damaged_end
    assert not read_log(tmp_path / "fixed.mcap", LogData).recovered


def _valid_bytes(tmp_path: Path) -> bytes:
    full = tmp_path / "valid.mcap"
    _finished_log(full, count=20)
    return full.read_bytes()


@pytest.mark.parametrize(
    "content",
    [
        pytest.param(b"", id="empty"),
        pytest.param(
            bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8)), id="random"
        ),
        pytest.param(b"tick,x,y\n0,0.0,0.0\n", id="text"),
        pytest.param(b"\x89MCAP0\r\n\x01\x20\x00", id="magic-then-garbage"),
        pytest.param(None, id="cut-in-header"),
    ],
)
def test_corrupt_input_raises_log_error_naming_the_file(
    tmp_path: Path, content: bytes | None
) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(_valid_bytes(tmp_path)[:20] if content is None else content)
    with pytest.raises(LogError, match=r"bad\.mcap"):
        read_log(path, LogData)
    with pytest.raises(LogError, match=r"bad\.mcap"):
        recover_log(path, tmp_path / "out.mcap")


def test_a_state_message_without_its_tick_raises_log_error_naming_the_file(
    tmp_path: Path,
) -> None:
    # A well-formed MCAP file whose nfdrive.State messages lack the "tick" key.
    source = tmp_path / "valid.mcap"
    _finished_log(source, count=5)
    path = tmp_path / "no-tick.mcap"
    with source.open("rb") as src, path.open("wb") as out:
        writer = Writer(out)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(src).iter_messages():
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            data = message.data
            if schema.name == "nfdrive.State":
                body = json.loads(data)
                del body["tick"]
                data = json.dumps(body).encode()
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        writer.finish()  # type: ignore[no-untyped-call]
    with pytest.raises(LogError, match=r"no-tick\.mcap.*without a valid tick"):
        read_log(path, LogData)


def test_missing_file_raises_log_error(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"nope\.mcap"):
        read_log(tmp_path / "nope.mcap", LogData)
