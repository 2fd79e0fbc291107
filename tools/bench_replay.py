"""How much faster than real time ``nfdrive replay`` goes on a 50 Hz mobile-base log::

    python tools/bench_replay.py [--log LOG] [--repeats 3] [--plus]

Without ``--log`` a log is made first: ``nfdrive sim`` in the paper's arena (67 s simulated at
50 Hz, 3364 ticks). Each repeat times reading the log (``read_source``), the replay through the
controller and the comparison with the summary (no figures), and the figures separately; the
best repeat is printed with the factor over real time (the log's duration over the wall time).
``--plus`` replays with the ``plus`` planner instead (a what-if).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from nfdrive.io.planar.log import LogData
from nfdrive.replay.compare import compare_planar
from nfdrive.replay.config import Edits
from nfdrive.replay.figures import write_replay_figures
from nfdrive.replay.planar import logged_trace, planar_settings, replay_planar
from nfdrive.replay.source import read_source
from nfdrive.runtime.clock import VirtualClock
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import Service


def make_log(folder: Path) -> Path:
    """A simulator log of the paper's arena."""
    path = folder / "paper.mcap"
    Service(load_config(), VirtualClock(), log_path=path).run()
    return path


def main() -> None:
    """Time the parts, print the best of ``--repeats``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="a mobile-base log (default: make one)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--plus", action="store_true", help="replay with the plus planner")
    args = parser.parse_args()
    edits = Edits(planner="plus") if args.plus else Edits()
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log if args.log is not None else make_log(Path(tmp))
        best: dict[str, float] = {}
        duration_s = 0.0
        ticks = 0
        for _ in range(args.repeats):
            times: dict[str, float] = {}
            start = time.perf_counter()
            data = read_source([log]).data
            assert isinstance(data, LogData)
            times["read"] = time.perf_counter() - start
            mark = time.perf_counter()
            logged_settings = planar_settings(data)
            settings = planar_settings(data, edits)
            replayed = replay_planar(data, settings)
            times["replay"] = time.perf_counter() - mark
            mark = time.perf_counter()
            logged = logged_trace(data)
            compare_planar(data, logged, replayed, settings, logged_settings, edits)
            times["compare"] = time.perf_counter() - mark
            times["total"] = time.perf_counter() - start
            mark = time.perf_counter()
            write_replay_figures(data, logged, replayed, Path(tmp) / "figures")
            times["figures"] = time.perf_counter() - mark
            for key, value in times.items():
                best[key] = min(best.get(key, value), value)
            duration_s = float(data.time_s[-1])
            ticks = data.ticks
    rate = ticks / duration_s if duration_s else 0.0
    print(f"log: {ticks} ticks, {duration_s:.1f} s at {rate:.0f} Hz, planner {settings.planner}")
    for key in ("read", "replay", "compare", "total", "figures"):
        print(f"  {key:8s} {best[key]:7.3f} s  ({duration_s / best[key]:6.1f}x real time)")
    per_tick_ms = best["replay"] / ticks * 1e3
    print(f"  replay per tick {per_tick_ms:.3f} ms (the 50 Hz budget is 20 ms)")


if __name__ == "__main__":
    main()
