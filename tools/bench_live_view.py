"""Benchmark of the live view (Foxglove WebSocket, ``[foxglove] listen``): the loop period of
``nfdrive run`` at 100 Hz (logging on) with no client, with a client subscribed to every
channel, and with a client subscribed to every channel that never reads (the server must drop
for it, never block the loop), interleaved in one run of this script.

    python tools/bench_live_view.py [--seconds 8] [--rounds 2]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import websockets
from websockets.typing import Subprotocol

REPO = Path(__file__).resolve().parents[1]
#: foxglove-sdk 0.30.3's name of Foxglove's WebSocket protocol.
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
CASES = ("no client", "client subscribed to every channel", "client that never reads")


def free_port() -> int:
    """A free TCP port on loopback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def config_text(port: int) -> str:
    """The default config at 100 Hz with the live view on ``port``, arena path absolute."""
    text = (REPO / "configs" / "default.toml").read_text()
    text = text.replace("rate_hz = 50.0", "rate_hz = 100.0")
    arena = REPO / "configs" / "arenas" / "paper_fig2.toml"
    text = text.replace('"arenas/paper_fig2.toml"', f'"{arena}"')
    return text + f'\n[foxglove]\nlisten = "127.0.0.1:{port}"\n'


async def _client(port: int, stop: threading.Event, read: bool, counter: list[int]) -> None:
    deadline = time.monotonic() + 30.0
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL])
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    async with ws:
        channels: list[int] = []
        while not channels:
            message = json.loads(await ws.recv())
            if message["op"] == "advertise":
                channels = [channel["id"] for channel in message["channels"]]
        subscriptions = [{"id": i, "channelId": c} for i, c in enumerate(channels, start=1)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        with contextlib.suppress(websockets.ConnectionClosed):  # the daemon's run ended
            while not stop.is_set():
                if read:
                    try:
                        data = await asyncio.wait_for(ws.recv(), 0.5)
                    except TimeoutError:
                        continue
                    if isinstance(data, bytes):
                        counter[0] += 1
                else:
                    await asyncio.sleep(0.2)  # subscribed, never reading: its buffers fill up


def run_case(folder: Path, case: str, seconds: float) -> tuple[dict[str, object], int]:
    """One daemon run; its final summary and the messages the client received."""
    port = free_port()
    config = folder / "live.toml"
    config.write_text(config_text(port))
    args = [sys.executable, "-m", "nfdrive", "run", str(config), "--duration", str(seconds)]
    args += ["--json", "--no-zenoh", "--log", str(folder / "live.mcap")]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    stop = threading.Event()
    counter = [0]
    thread = None
    if case != CASES[0]:
        read = case == CASES[1]
        thread = threading.Thread(
            target=lambda: asyncio.run(_client(port, stop, read, counter)), daemon=True
        )
        thread.start()
    out, _ = proc.communicate(timeout=seconds + 60)
    stop.set()
    if thread is not None:
        thread.join(timeout=10)
    summary: dict[str, object] = json.loads(out.strip().splitlines()[-1])
    return summary, counter[0]


def main() -> None:
    """Run every case ``--rounds`` times, interleaved, and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    rows: dict[str, list[tuple[dict[str, float], int, int, int]]] = {case: [] for case in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for case in CASES:
                summary, received = run_case(Path(tmp), case, args.seconds)
                loop = summary["loop"]
                assert isinstance(loop, dict)
                overruns, ticks = summary["overruns"], summary["ticks"]
                assert isinstance(overruns, int)
                assert isinstance(ticks, int)
                rows[case].append((loop, overruns, ticks, received))
    print(
        "| 100 Hz, logging on | period median (ms) | p99 (ms) | max (ms) | overruns | ticks "
        "| messages received |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for case, runs in rows.items():
        for loop, overruns, ticks, received in runs:
            print(
                f"| {case} | {loop['period_median_ms']:.3f} | {loop['period_p99_ms']:.3f} | "
                f"{loop['period_max_ms']:.3f} | {overruns} | {ticks} | {received} |"
            )
    for case, runs in rows.items():
        p99 = np.median([loop["period_p99_ms"] for loop, *_ in runs])
        print(f"{case}: median p99 over {len(runs)} runs {p99:.3f} ms")


if __name__ == "__main__":
    main()
