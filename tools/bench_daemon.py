"""Benchmark of the daemon over Zenoh on loopback (issue: the daemon).

Runs ``nfdrive run`` as a separate process on the embedded default robot and reports

* the latency from a tick to its ``state`` message arriving at a subscriber (100 Hz loop,
  state published at 100 Hz), from the tick's log stamp to the receive time on this machine;
* the loop period jitter at 100 Hz and 500 Hz with Zenoh publishing and MCAP logging on versus
  off, measured in the same run of this script.

    python tools/bench_daemon.py [--seconds 8]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from nfdrive.bench import daemon_command, daemon_summary, free_port
from nfdrive.client import Robot


def run_daemon(
    folder: Path, rate_hz: float, seconds: float, on: bool, latency: list[float] | None
) -> dict[str, object]:
    """One daemon run (``nfdrive.bench.daemon_command``); returns its final summary (and fills
    ``latency`` in ms if given)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = daemon_command(folder, rate_hz, seconds, log_and_zenoh=on, endpoint=endpoint)
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    robot = None
    if latency is not None:
        robot = Robot("r1", connect=[endpoint])

        def on_state(state: dict[str, object]) -> None:
            stamp = state["stamp_ns"]
            assert isinstance(stamp, int)
            latency.append((time.time_ns() - stamp) / 1e6)

        robot.subscribe("state", on_state)
    out, _ = proc.communicate(timeout=seconds + 60)
    if robot is not None:
        robot.close()
    return daemon_summary(out)


def main() -> None:
    """Run every case and print Markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    args = parser.parse_args()
    rows = []
    latency: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for rate in (100.0, 500.0):
            for on in (False, True):
                lat = latency if (rate == 100.0 and on) else None
                summary = run_daemon(folder, rate, args.seconds, on, lat)
                loop = summary["loop"]
                assert isinstance(loop, dict)
                rows.append((rate, on, loop, summary["overruns"], summary["ticks"]))
    print(
        "| loop | publishing + logging | period median (ms) | p99 (ms) | max (ms) "
        "| overruns | ticks |"
    )
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: |")
    for rate, on, loop, overruns, ticks in rows:
        print(
            f"| {rate:.0f} Hz | {'on' if on else 'off'} | {loop['period_median_ms']:.3f} | "
            f"{loop['period_p99_ms']:.3f} | {loop['period_max_ms']:.3f} | {overruns} | {ticks} |"
        )
    values = np.array(latency)
    print()
    print(
        f"tick -> state received, 100 Hz, {values.size} messages: "
        f"median {np.median(values):.2f} ms, p99 {np.percentile(values, 99):.2f} ms"
    )


if __name__ == "__main__":
    main()
