"""The raw-client robustness battery: malformed, oversized, flooding and wildcard queries sent
to a running daemon on loopback, with access control off and on. Counts and sizes are fixed,
every wait is bounded; the daemon's loop health and memory are measured across the battery.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson
import pytest
import zenoh

from nfdrive.client import Robot

from .daemon_helpers import (
    Answer,
    acl_config,
    daemon,
    free_port,
    raw_get,
    raw_session,
    rss_kib,
    wait_for,
    wait_ready,
    write_config,
)

#: Malformed goals and params, each answered with an error naming the problem.
MALFORMED: list[tuple[str, bytes]] = [
    ("cmd/goal", b"not json"),
    ("cmd/goal", b"\xff\xfe\x00"),
    ("cmd/goal", b'{"x_m": NaN, "y_m": 1}'),
    ("cmd/goal", b'{"x_m": 1e999, "y_m": 1}'),
    ("cmd/goal", b'{"x_m": "a", "y_m": 1}'),
    ("cmd/goal", b'{"x_m": 1}'),
    ("cmd/goal", b"[1, 2]"),
    ("cmd/goal", b"[" * 5000 + b"]" * 5000),
    ("cmd/goal", b'{"x_m": 1, "y_m": 1, "tolerance_m": 1e300}'),
    ("cmd/goal", b'{"x_m": 1, "y_m": 1, "tolerance_m": 1e-300}'),
    ("cmd/goal", b'{"x_m": 100000, "y_m": 1}'),
    ("cmd/goal", b'{"x_m": 1, "y_m": 1, "' + b"k" * 50_000 + b'": 1}'),
    ("params", b'{"set": []}'),
    ("params", b'{"set": {"speed_beta": "fast"}}'),
    ("params", b'{"set": {"tau_s": 1.0}}'),
]
ROUNDS = 5
#: Wildcards that intersect command keys; none may run a command.
WILDCARDS = ["nfdrive/**", "nfdrive/r1/**", "nfdrive/r1/cmd/*", "nfdrive/r1/cmd/re$*"]
#: Payloads over the limit (64 KiB): refused unread; over 16 times it: dropped by Zenoh.
OVER_LIMIT_BYTES = 100_000
HUGE_BYTES = 30 * 1024 * 1024
HUGE_QUERIES = 20
FLOOD_GOALS = 2000
FLOOD_ESTOP_EVERY = 100
FLOOD_STATUS = 2000


@dataclass
class Report:
    """What the battery saw."""

    answers: dict[str, list[Answer]] = field(default_factory=dict)
    goal_before: Any = None
    goal_after_malformed: Any = None
    state_before: dict[str, Any] = field(default_factory=dict)
    state_after: dict[str, Any] = field(default_factory=dict)
    rss_before_kib: int = 0
    rss_after_kib: int = 0
    rss_peak_kib: int = 0
    resumed: bool = False
    period_ns: int = 20_000_000


class Batch:
    """Queries sent without waiting, their answers collected; :meth:`wait` until all are done."""

    def __init__(self) -> None:
        self.answers: list[Answer] = []
        self._lock = threading.Lock()
        self._pending = 0
        self._done = threading.Condition(self._lock)

    def get(
        self, session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float
    ) -> None:
        with self._lock:
            self._pending += 1
        session.get(
            key,
            zenoh.handlers.Callback(self._on_reply, self._finished, indirect=False),
            payload=payload,
            timeout=timeout_s,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )

    def _on_reply(self, reply: zenoh.Reply) -> None:
        sample = reply.ok if reply.ok is not None else reply.err
        data = b"" if sample is None else sample.payload.to_bytes()
        if reply.ok is None and data == b"Timeout":
            return
        body = orjson.loads(data) if data.startswith(b"{") else None
        with self._lock:
            self.answers.append(Answer(reply.ok is not None, body, len(data), None))

    def _finished(self) -> None:
        with self._done:
            self._pending -= 1
            self._done.notify_all()

    def wait(self, timeout_s: float) -> None:
        with self._done:
            assert self._done.wait_for(lambda: self._pending == 0, timeout_s), "queries hang"


def run_battery(operator: zenoh.Session, viewer: zenoh.Session, pid: int) -> Report:
    """The battery: ``operator`` sends commands, ``viewer`` the abuse a reader can send."""
    report = Report()
    robot = Robot("r1", session=operator)
    watcher = Robot("r1", session=viewer)
    try:
        wait_ready(robot)
        wait_ready(watcher)  # both sessions connected (they opened before the daemon listened)
        wait_for(lambda: robot.state()["mode"] == "moving", 10.0, "the robot to move")
        report.state_before = robot.state()
        Path(f"/proc/{pid}/clear_refs").write_text("5")  # the peak (VmHWM) starts from now
        report.rss_before_kib = rss_kib(pid)["VmRSS"]
        report.goal_before = robot.status()["goal"]

        malformed = Batch()
        for _ in range(ROUNDS):
            for name, payload in MALFORMED:
                malformed.get(operator, f"nfdrive/r1/{name}", payload, 5.0)
        malformed.wait(20.0)
        report.answers["malformed"] = malformed.answers
        report.goal_after_malformed = robot.status()["goal"]

        over = b'{"x_m": 1, "y_m": 1, "pad": "' + b"a" * OVER_LIMIT_BYTES + b'"}'
        report.answers["over_limit_goal"] = raw_get(operator, "nfdrive/r1/cmd/goal", over)
        report.answers["over_limit_status"] = raw_get(viewer, "nfdrive/r1/status", over)
        huge = Batch()
        blob = b'{"pad": "' + b"a" * HUGE_BYTES + b'"}'
        for _ in range(HUGE_QUERIES):
            huge.get(viewer, "nfdrive/r1/status", blob, 5.0)
        huge.wait(60.0)
        report.answers["huge"] = huge.answers

        report.answers["wildcards"] = [a for key in WILDCARDS for a in raw_get(operator, key)]

        goals, estops, statuses = Batch(), Batch(), Batch()
        goal = orjson.dumps({"x_m": 30.0, "y_m": 5.0})
        for i in range(FLOOD_GOALS):
            goals.get(operator, "nfdrive/r1/cmd/goal", goal, 10.0)
            if i % FLOOD_ESTOP_EVERY == FLOOD_ESTOP_EVERY - 1:
                estops.get(operator, "nfdrive/r1/cmd/estop", None, 10.0)
        for _ in range(FLOOD_STATUS):
            statuses.get(viewer, "nfdrive/r1/status", b"ignored", 10.0)
        for batch in (goals, estops, statuses):
            batch.wait(60.0)
        report.answers["flood_goals"] = goals.answers
        report.answers["flood_estops"] = estops.answers
        report.answers["flood_status"] = statuses.answers

        report.state_after = robot.state()
        memory = rss_kib(pid)
        report.rss_after_kib, report.rss_peak_kib = memory["VmRSS"], memory["VmHWM"]
        # and the robot still obeys its operator
        robot.reset()
        robot.resume()
        wait_for(lambda: robot.state()["mode"] == "moving", 10.0, "motion after the battery")
        report.resumed = True
    finally:
        robot.close()
        watcher.close()
    return report


@pytest.fixture(scope="module", params=["open", "acl"])
def battery(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Report:
    """The battery against r1, once per module and access-control setting."""
    tmp_path: Path = tmp_path_factory.mktemp(f"battery-{request.param}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    acl = request.param == "acl"
    config = acl_config(tmp_path, endpoint) if acl else write_config(tmp_path, "r1.toml")
    args = () if acl else ("--listen", endpoint)
    with daemon(tmp_path, config, *args) as process:
        operator = raw_session(endpoint, "operator" if acl else None)
        viewer = raw_session(endpoint, "viewer" if acl else None)
        try:
            return run_battery(operator, viewer, process.proc.pid)
        finally:
            operator.close()  # type: ignore[no-untyped-call]
            viewer.close()  # type: ignore[no-untyped-call]


def errors(answers: list[Answer]) -> Iterator[str]:
    for answer in answers:
        assert not answer.ok, answer
        yield answer.error


def test_the_battery_gets_the_documented_answers(battery: Report) -> None:
    malformed = battery.answers["malformed"]
    assert len(malformed) == ROUNDS * len(MALFORMED)
    assert all(e for e in errors(malformed))  # each names its problem
    assert max(a.size_bytes for a in malformed) < 400  # nothing echoed in full
    assert battery.goal_after_malformed == battery.goal_before  # and nothing changed

    assert ["over the limit" in e for e in errors(battery.answers["over_limit_goal"])] == [True]
    [status] = battery.answers["over_limit_status"]
    assert status.ok  # no payload expected there: ignored
    assert battery.answers["huge"] == []  # dropped by Zenoh while reassembling

    # Open, every command queryable refuses a wildcard; with the ACL it never arrives.
    for error in errors(battery.answers["wildcards"]):
        assert "a command runs only on its exact key" in error

    estops = battery.answers["flood_estops"]
    assert len(estops) == FLOOD_GOALS // FLOOD_ESTOP_EVERY
    assert all(a.ok for a in estops)  # never refused for load
    goals = battery.answers["flood_goals"]
    assert len(goals) == FLOOD_GOALS
    refused = {a.error for a in goals if not a.ok}
    # Goals queued before the first e-stop are taken, the rest refused: latched, or load.
    assert refused <= {
        "e-stop is latched: no goal until cmd/reset",
        "too many commands waiting; try again",
    }
    statuses = battery.answers["flood_status"]
    assert len(statuses) == FLOOD_STATUS
    assert all(a.ok for a in statuses)
    assert battery.state_after["mode"] == "estop"
    assert battery.resumed


#: Share of the battery's loop slots that may be missed. The loop's own tick takes 1-2 ms of its
#: 20 ms period; with payloads bounded before parsing, each query costs the daemon tens of
#: microseconds of Python on Zenoh's thread, so the battery cannot hold the loop off its
#: deadlines for long. What remains is a loaded shared machine delaying a sleeping process now
#: and then. Before the limit, one viewer's 10 MB payloads cost the loop 30-40 % of its slots.
MAX_MISSED_SHARE = 0.05


def test_the_loop_keeps_its_period_during_the_battery(battery: Report) -> None:
    before, after = battery.state_before, battery.state_after
    slots = round((after["stamp_ns"] - before["stamp_ns"]) / battery.period_ns)
    ticks = after["tick"] - before["tick"]
    overruns = after["overruns"] - before["overruns"]
    print(f"battery: {slots} slots, {ticks} ticks, {overruns} overruns")
    assert slots > 50  # the battery lasted at least a second: the share means something
    assert slots - ticks <= MAX_MISSED_SHARE * slots
    assert overruns <= MAX_MISSED_SHARE * slots


#: Largest growth of the daemon's resident memory across the battery, at its peak. Zenoh drops
#: a message over max_message_bytes (1 MiB) while reassembling it, each link reassembles one
#: message per channel at a time, and each query is answered on the thread that received it
#: (no queue of queries): the battery's two sessions can hold a few MiB; the command queue holds
#: at most 256 small commands. The rest is allocator and Zenoh pool slack. Before the limit, the
#: battery's 30 MB queries took the daemon from 56 to 297 MiB (387 MiB at its peak).
MAX_RSS_GROWTH_KIB = 32 * 1024


def test_the_daemons_memory_stays_bounded_across_the_battery(battery: Report) -> None:
    grown = battery.rss_after_kib - battery.rss_before_kib
    peak = battery.rss_peak_kib - battery.rss_before_kib
    print(f"battery: RSS {battery.rss_before_kib} KiB before, grew {grown} KiB, peak +{peak} KiB")
    assert peak <= MAX_RSS_GROWTH_KIB
