"""The live view: a real WebSocket client speaking Foxglove's protocol subscribes to the scan and
the pose and receives them, from a view fed with ticks and from a running daemon; the daemon's
log and its live messages share one time base (Unix time in real time)."""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import time
from pathlib import Path
from typing import Any

import pytest
import websockets
from websockets.asyncio.client import ClientConnection
from websockets.typing import Subprotocol

from nfdrive.errors import ConfigError, LogError
from nfdrive.io.foxglove_schemas import decode
from nfdrive.io.live import LiveView, loopback_address
from nfdrive.io.mcap_log import McapRecorder
from nfdrive.io.planar.log import PlanarLayout
from nfdrive.io.planar.synthetic import synthetic_header, synthetic_ticks
from nfdrive.runtime.config import default_config_path, parse_config

from .daemon_helpers import daemon, free_port, wait_for, write_config
from .foxglove_helpers import assert_one_time_base, log_channels

#: foxglove-sdk 0.30.3 names Foxglove's WebSocket protocol (foxglove.websocket.v1) so.
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
#: Binary server message: message data (opcode, subscription id u32, log time u64, payload).
MESSAGE_DATA = 0x01
WANTED = {"/nfdrive/scan": "foxglove.LaserScan", "/nfdrive/pose": "foxglove.PoseInFrame"}


async def _connect(port: int, timeout_s: float) -> ClientConnection:
    """Connect once the server listens (a daemon takes a moment to start)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await websockets.connect(
                f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5
            )
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def _receive_scan_and_pose(
    port: int,
    count: int,
    timeout_s: float,
    on_subscribed: Any = None,
    payloads: dict[tuple[str, int], bytes] | None = None,
) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Subscribe to scan and pose and collect ``count`` messages of each: (log time, message);
    their bytes into ``payloads`` by (topic, log time) if given."""
    ws = await _connect(port, timeout_s)
    try:
        deadline = time.monotonic() + timeout_s
        channels: dict[str, int] = {}
        while set(WANTED) - set(channels):
            message = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
            if message["op"] == "advertise":
                for channel in message["channels"]:
                    channels[channel["topic"]] = channel["id"]
                    if channel["topic"] in WANTED:
                        assert channel["encoding"] == "protobuf"
                        assert channel["schemaName"] == WANTED[channel["topic"]]
        topics = dict(enumerate(WANTED, start=1))
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": index, "channelId": channels[topic]}
                        for index, topic in topics.items()
                    ],
                }
            )
        )
        if on_subscribed is not None:
            on_subscribed()
        got: dict[str, list[tuple[int, dict[str, Any]]]] = {topic: [] for topic in WANTED}
        while any(len(v) < count for v in got.values()):
            assert time.monotonic() < deadline, f"only {[len(v) for v in got.values()]} messages"
            data = await asyncio.wait_for(ws.recv(), timeout_s)
            if isinstance(data, bytes) and data[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from("<IQ", data, 1)
                topic = topics[subscription]
                got[topic].append((log_time, decode(WANTED[topic], data[13:])))
                if payloads is not None:
                    payloads[topic, log_time] = data[13:]
        return got
    finally:
        await ws.close()


def test_a_client_subscribes_to_scan_and_pose_and_receives_them() -> None:
    header = synthetic_header()
    ticks = list(synthetic_ticks(header, 400))
    with LiveView("127.0.0.1:0", PlanarLayout, name="r1") as view:

        def feed() -> None:
            view.start(header)
            # At a loop's pace (1 ms a tick), not in one burst: the view's queue holds 8 and a
            # burst right after the subscription may be logged before the server has it (the
            # client then waited for messages that never came, in a loaded full run); the
            # pose goes at most at 50 Hz of log time, so the view needs a few ticks 20 ms apart.
            for tick in ticks:
                view.offer(tick)  # never blocks: what the view cannot take it drops
                time.sleep(0.001)

        got = asyncio.run(_receive_scan_and_pose(view.port, 3, 30.0, feed))

    by_stamp = {tick.stamp_ns: tick for tick in ticks}
    for log_time, scan in got["/nfdrive/scan"]:
        tick = by_stamp[log_time]
        assert scan["frame_id"] == "laser"
        assert scan["ranges"] == list(tick.scan.ranges_m)  # inf stays inf
        assert scan["timestamp"] == {"sec": 0, "nsec": tick.stamp_ns}
    for log_time, pose in got["/nfdrive/pose"]:
        assert pose["pose"]["position"]["x"] == by_stamp[log_time].pose.x_m


def test_with_a_log_each_tick_is_encoded_once_and_the_view_sends_the_logs_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    header = synthetic_header()
    ticks = list(synthetic_ticks(header, 400))
    built: list[int] = []
    tick_messages = PlanarLayout.tick_messages

    def counted(self: PlanarLayout, record: Any) -> Any:
        built.append(record.tick)
        return tick_messages(self, record)

    monkeypatch.setattr(PlanarLayout, "tick_messages", counted)
    path = tmp_path / "both.mcap"
    payloads: dict[tuple[str, int], bytes] = {}
    with LiveView("127.0.0.1:0", PlanarLayout, name="r1") as view:

        def feed() -> None:
            view.start(header)
            layout = PlanarLayout(header)
            with McapRecorder(
                path, layout, block_when_full=True, on_encoded=view.offer_encoded
            ) as recorder:
                for tick in ticks:
                    recorder.record(tick)

        got = asyncio.run(_receive_scan_and_pose(view.port, 3, 30.0, feed, payloads))

    # Built (and encoded) once per tick: by the recorder, never again by the view's thread.
    assert sorted(built) == [tick.tick for tick in ticks]
    by_stamp = {tick.stamp_ns: tick for tick in ticks}
    for log_time, scan in got["/nfdrive/scan"]:
        assert scan["ranges"] == list(by_stamp[log_time].scan.ranges_m)
    logged = log_channels(path)
    for topic in WANTED:
        in_log = dict(zip(logged.log_times[topic], logged.raw[topic], strict=True))
        sent = {stamp: data for (where, stamp), data in payloads.items() if where == topic}
        assert sent, topic
        for stamp, data in sent.items():
            assert data == in_log[stamp], topic


def test_live_view_listens_on_loopback_only() -> None:
    assert loopback_address("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert loopback_address("localhost:0") == ("127.0.0.1", 0)
    assert loopback_address("[::1]:8765") == ("::1", 8765)
    for bad in ("0.0.0.0:8765", "192.168.1.5:8765", "example.org:8765", "8765", "127.0.0.1:x"):
        with pytest.raises(ValueError, match="expected"):
            loopback_address(bad)
    with pytest.raises(LogError, match="loopback"):
        LiveView("10.0.0.1:8765", PlanarLayout, name="r1")
    text = default_config_path().read_text() + '\n[foxglove]\nlisten = "0.0.0.0:8765"\n'
    with pytest.raises(ConfigError, match=r"bad\.toml: foxglove\.listen: expected a loopback"):
        parse_config(text, name="bad.toml", base_dir=default_config_path().parent)


def test_daemon_serves_scan_and_pose_live_and_logs_on_unix_time(tmp_path: Path) -> None:
    port, zenoh_port = free_port(), free_port()
    config = write_config(tmp_path, "r1.toml")
    with config.open("a") as out:
        out.write(f'\n[foxglove]\nlisten = "127.0.0.1:{port}"\n')
    log = tmp_path / "live.mcap"
    started_ns = time.time_ns()
    with daemon(
        tmp_path, config, "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--log", str(log)
    ) as process:
        got = asyncio.run(_receive_scan_and_pose(port, 5, 60.0))
        process.signal(signal.SIGTERM)
        assert process.wait(20.0) == 0
    ended_ns = time.time_ns()

    for topic, messages in got.items():
        for log_time, message in messages:
            # Unix time, the log's clock: the scan was on the monotonic clock before.
            assert started_ns <= log_time <= ended_ns, topic
            stamp = message["timestamp"]["sec"] * 1_000_000_000 + message["timestamp"]["nsec"]
            assert stamp == log_time, topic
    wait_for(log.exists, 5.0, "the log")
    assert_one_time_base(log_channels(log), started_ns, ended_ns)


def test_a_failed_live_view_is_said_at_once_and_the_run_goes_on(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from nfdrive.io.messages import EventRecord
    from nfdrive.runtime.clock import VirtualClock
    from nfdrive.runtime.result import Outcome
    from nfdrive.runtime.service import Service

    def unencodable(self: LiveView, item: Any, layout: Any) -> None:
        raise ValueError("cannot encode this")

    monkeypatch.setattr(LiveView, "_send", unencodable)
    text = default_config_path().read_text() + '\n[foxglove]\nlisten = "127.0.0.1:0"\n'
    config = parse_config(text, name="live.toml", base_dir=default_config_path().parent)
    events: list[EventRecord] = []
    result = Service(config, VirtualClock(), on_event=events.append).run()
    kinds = [event.kind for event in events]
    assert result.outcome is Outcome.REACHED
    assert "live_view_failed" in kinds
    # Said while the robot drives (the view's thread fails at its first message), not only at
    # shutdown; and once.
    assert kinds.index("live_view_failed") < kinds.index("shutdown")
    assert kinds.count("live_view_failed") == 1
    failure = events[kinds.index("live_view_failed")]
    assert "cannot encode this" in failure.detail
