"""Benchmark of the daemon's command plane under abuse, with a raw Zenoh client on loopback.

Runs ``nfdrive run`` as its own process on the embedded default robot (50 Hz loop, ``state``
at 50 Hz so that an e-stop shows within a tick) and reports

* e-stop latency: from sending ``cmd/estop`` to the first ``state`` message in mode ``estop``
  (includes up to one tick of waiting and one publish period), quiet and while another process
  sends 10 MB payloads to ``status`` as fast as its link takes them;
* the loop's missed slots (``overruns``/``skipped``, from the daemon's own clock: slots elapsed
  on its ``stamp_ns`` minus ticks run) in each case;
* a goal flood (3 processes sending goals as fast as they can, 200 e-stops meanwhile, one
  every 20 ms): e-stops answered ok / refused / not at all;
* the daemon's RSS before and after 20 queries of 30 MB, and its peak (VmHWM).

Only raw Zenoh calls on exact keys, so the same script measures an older daemon too::

    python tools/bench_command_plane.py [--samples 20] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the raw client and /proc reader of the daemon tests
from tests.daemon_helpers import free_port, raw_session, rss_kib  # noqa: E402

#: Processes sending goals as fast as they can in the flood case, and e-stops sent meanwhile.
FLOODERS = 3
FLOOD_ESTOPS = 200

#: Sent by the ``attack`` role, as fast as its link takes it.
ATTACK_PAYLOAD_BYTES = 10 * 1024 * 1024


def attack(endpoint: str) -> None:
    """The ``attack`` role (its own process): 10 MB payloads to ``status``, one every 20 ms."""
    session = raw_session(endpoint)
    payload = b'{"pad": "' + b"a" * ATTACK_PAYLOAD_BYTES + b'"}'
    print("ready", flush=True)
    while True:
        session.get("nfdrive/r1/status", lambda reply: None, payload=payload, timeout=2.0)
        time.sleep(0.02)


def flood(endpoint: str) -> None:
    """The ``flood`` role (its own process): goals as fast as it can send them."""
    session = raw_session(endpoint)
    goal = orjson.dumps({"x_m": 30.0, "y_m": 0.0})
    print("ready", flush=True)
    while True:
        session.get("nfdrive/r1/cmd/goal", lambda reply: None, payload=goal, timeout=5.0)


def start_role(role: str, endpoint: str) -> subprocess.Popen[str]:
    """This script in another process, in ``role``, once it is connected."""
    process = subprocess.Popen(
        [sys.executable, __file__, "--role", role, "--endpoint", endpoint],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert process.stdout is not None
    process.stdout.readline()
    return process


class Watch:
    """Every ``state`` message of r1 from now on, with its receive time."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Condition()
        self.states: list[tuple[float, dict[str, Any]]] = []
        self.sub = session.declare_subscriber("nfdrive/r1/state", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        state = orjson.loads(sample.payload.to_bytes())
        with self.lock:
            self.states.append((time.perf_counter(), state))
            self.lock.notify_all()

    def wait(self, predicate: Any, timeout_s: float) -> tuple[float, dict[str, Any]] | None:
        """The first state arriving from now on that satisfies ``predicate``."""
        deadline = time.perf_counter() + timeout_s
        with self.lock:
            seen = len(self.states)
            while True:
                for received, state in self.states[seen:]:
                    if predicate(state):
                        return received, state
                seen = len(self.states)
                left = deadline - time.perf_counter()
                if left <= 0:
                    return None
                self.lock.wait(left)

    def latest(self) -> dict[str, Any]:
        found = self.wait(lambda s: True, 5.0)
        assert found is not None, "no state from the daemon"
        return found[1]


def ask(session: zenoh.Session, name: str, timeout_s: float = 3.0) -> dict[str, Any] | None:
    for reply in session.get(f"nfdrive/r1/{name}", timeout=timeout_s):
        if reply.ok is not None:
            answer: dict[str, Any] = orjson.loads(reply.ok.payload.to_bytes())
            return answer
        if reply.err is not None:
            refused: dict[str, Any] = orjson.loads(reply.err.payload.to_bytes())
            return refused
    return None


def missed_slots(before: dict[str, Any], after: dict[str, Any], period_ns: int) -> tuple[int, int]:
    """(slots elapsed on the daemon's clock, slots it did not run a tick in)."""
    slots = round((after["stamp_ns"] - before["stamp_ns"]) / period_ns)
    return slots, slots - (after["tick"] - before["tick"])


def estop_latencies(session: zenoh.Session, watch: Watch, samples: int) -> list[float]:
    out = []
    for _ in range(samples):
        watch.wait(lambda s: s["mode"] == "moving" and s["command"]["linear_mps"] > 0.5, 10.0)
        sent = time.perf_counter()
        ask(session, "cmd/estop")
        found = watch.wait(lambda s: s["mode"] == "estop", 5.0)
        if found is not None:
            out.append((found[0] - sent) * 1e3)
        ask(session, "cmd/reset", 10.0)
        ask(session, "cmd/resume")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--role", choices=["attack", "flood"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role is not None:
        (attack if args.role == "attack" else flood)(args.endpoint)
        return
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        text = (REPO / "configs" / "default.toml").read_text()
        text = text.replace("state_hz = 20.0", "state_hz = 50.0")
        arena = REPO / "configs" / "arenas" / "paper_fig2.toml"
        config = Path(tmp) / "bench.toml"
        config.write_text(text.replace('"arenas/paper_fig2.toml"', f'"{arena}"'))
        daemon = subprocess.Popen(
            [sys.executable, "-m", "nfdrive", "run", str(config), "--listen", endpoint],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        attacker: subprocess.Popen[str] | None = None
        session = raw_session(endpoint)
        try:
            watch = Watch(session)
            watch.latest()
            memory = {"start": rss_kib(daemon.pid)}
            period_ns = 20_000_000

            before = watch.latest()
            quiet = estop_latencies(session, watch, args.samples)
            slots, missed = missed_slots(before, watch.latest(), period_ns)
            results["quiet"] = {"estop_ms": quiet, "slots": slots, "missed": missed}

            attacker = start_role("attack", endpoint)
            time.sleep(1.0)
            before = watch.latest()
            attacked = estop_latencies(session, watch, args.samples)
            slots, missed = missed_slots(before, watch.latest(), period_ns)
            results["10MB_status_flood"] = {"estop_ms": attacked, "slots": slots, "missed": missed}
            os.kill(attacker.pid, signal.SIGKILL)
            attacker.wait()
            attacker = None

            flooders = [start_role("flood", endpoint) for _ in range(FLOODERS)]
            time.sleep(1.0)
            counts = {"ok": 0, "refused": 0, "none": 0}
            refusals: list[str] = []
            for _ in range(FLOOD_ESTOPS):
                answer = ask(session, "cmd/estop", 5.0)
                if answer is None:
                    counts["none"] += 1
                elif answer.get("ok"):
                    counts["ok"] += 1
                else:
                    counts["refused"] += 1
                    refusals.append(str(answer.get("error")))
                time.sleep(0.02)
            for flooder in flooders:
                os.kill(flooder.pid, signal.SIGKILL)
                flooder.wait()
            results["goal_flood_estops"] = {**counts, "refusals": sorted(set(refusals))}
            ask(session, "cmd/reset", 10.0)
            ask(session, "cmd/resume")

            memory["before"] = rss_kib(daemon.pid)
            big = b'{"pad": "' + b"a" * (30 * 1024 * 1024) + b'"}'
            for _ in range(20):
                for _reply in session.get("nfdrive/r1/status", payload=big, timeout=3.0):
                    pass
            time.sleep(1.0)
            memory["after"] = rss_kib(daemon.pid)
            results["memory_kib"] = memory
        finally:
            if attacker is not None:
                os.kill(attacker.pid, signal.SIGKILL)
                attacker.wait()
            session.close()  # type: ignore[no-untyped-call]
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(timeout=20)
    for case in ("quiet", "10MB_status_flood"):
        r = results[case]
        ms = np.asarray(r["estop_ms"])
        print(
            f"{case:>18}: e-stop to state median {np.median(ms):6.1f} ms, max {ms.max():6.1f} ms "
            f"({ms.size} samples); missed slots {r['missed']} of {r['slots']}"
        )
    print(f"goal flood: e-stops {results['goal_flood_estops']}")
    mib = {k: v["VmRSS"] / 1024 for k, v in results["memory_kib"].items()}
    peak = results["memory_kib"]["after"]["VmHWM"] / 1024
    print(
        f"RSS: {mib['start']:.0f} MiB at start, {mib['before']:.0f} MiB after the floods, "
        f"{mib['after']:.0f} MiB after 20 x 30 MB, peak {peak:.0f} MiB"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
