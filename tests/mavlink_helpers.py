"""The emulated autopilot as a process, the daemon's service on a thread, configs: what the
MAVLink hardware-in-the-loop tests share.

Every test takes its own free ports (``udpin`` sets SO_REUSEADDR, so a shared fixed port would
let tests steal each other's packets), ends only the process it started, by its PID, and closes
every socket.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from nfdrive.drivers import Driver
from nfdrive.drivers.mavlink import MavlinkDriver
from nfdrive.drivers.ranges import RangeComposedDriver
from nfdrive.io.messages import EventRecord
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.runtime.clock import MonotonicClock
from nfdrive.runtime.config import load_config, with_driver_options
from nfdrive.runtime.service import RunResult, Service, create_driver
from nfdrive.sim.arena import load_arena

REPO = Path(__file__).resolve().parents[1]
ROVER_CONFIG = REPO / "configs" / "mavlink_rover.toml"
PROXIMITY_CONFIG = REPO / "configs" / "mavlink_proximity.toml"
PAPER_ARENA = REPO / "configs" / "arenas" / "paper_fig2.toml"
#: The target of the paper's arena: the shipped rover configs start idle without it.
PAPER_GOAL = load_arena(PAPER_ARENA).goal


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Autopilot:
    """The emulated autopilot process and its JSON control channel."""

    def __init__(self, proc: subprocess.Popen[str], control_port: int) -> None:
        self.proc = proc
        self.control_port = control_port
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(3.0)

    def control(self, **request: Any) -> dict[str, Any]:
        """Send one control request and return the reply."""
        self._sock.sendto(json.dumps(request).encode(), ("127.0.0.1", self.control_port))
        data, _ = self._sock.recvfrom(65536)
        reply: dict[str, Any] = json.loads(data)
        assert reply["ok"], reply
        return reply

    def status(self) -> dict[str, Any]:
        """The emulator's status."""
        return self.control(cmd="status")

    def wait_for(
        self, what: str, ready: Callable[[dict[str, Any]], bool], timeout_s: float = 10.0
    ) -> dict[str, Any]:
        """Poll the status until ``ready`` holds."""
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status()
            if ready(status):
                return status
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}: {status}")
            time.sleep(0.05)

    def close(self) -> None:
        """Quit the process (by its PID only) and close the sockets and pipes."""
        try:
            if self.proc.poll() is None:
                try:
                    self._sock.sendto(b'{"cmd": "quit"}', ("127.0.0.1", self.control_port))
                    self.proc.wait(timeout=3.0)
                except (OSError, subprocess.TimeoutExpired):
                    self.proc.terminate()
                    try:
                        self.proc.wait(timeout=3.0)
                    except subprocess.TimeoutExpired:
                        self.proc.kill()
                        self.proc.wait(timeout=3.0)
        finally:
            self._sock.close()
            for pipe in (self.proc.stdout, self.proc.stderr):
                if pipe is not None:
                    pipe.close()


@contextmanager
def autopilot(port: int, *args: str, arena: Path = PAPER_ARENA) -> Iterator[Autopilot]:
    """Start ``python -m nfdrive.sim.emulators.autopilot`` sending to ``port``; quit it
    afterwards."""
    control_port = free_udp_port()
    cmd = [
        sys.executable,
        "-m",
        "nfdrive.sim.emulators.autopilot",
        "--port",
        str(port),
        "--control-port",
        str(control_port),
        "--arena",
        str(arena),
        *args,
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO
    )
    ap = Autopilot(proc, control_port)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 20.0)
        line = proc.stdout.readline() if ready else ""
        if line.strip() != "ready":
            raise AssertionError(f"autopilot did not start: {line!r}")
        yield ap
    finally:
        ap.close()


def faster(config: PlanarConfig) -> PlanarConfig:
    """The robot at 15 units/s (the shipped configs: 5), to keep the tests short."""
    return dataclasses.replace(
        config,
        robot=dataclasses.replace(
            config.robot, max_linear_mps=15.0, max_angular_radps=3.0, max_linear_accel_mps2=8.0
        ),
        controller=dataclasses.replace(config.controller, cruise_speed_mps=15.0),
    )


def rover_config(
    port: int,
    *,
    fast: bool = True,
    path: Path = ROVER_CONFIG,
    observation_age_s: float = 0.5,
    **driver_options: Any,
) -> PlanarConfig:
    """A shipped MAVLink config on ``port`` with the paper arena's goal; ``fast`` triples the
    speed (15 units/s).

    The loop's stale-data limit is 0.5 s here (shipped: 0.25 s): on a loaded 2-core machine
    the emulator's process is now and then held up for longer than 0.25 s, and a stale-pose
    fault is not what these tests are about (the test of the stale-data layers keeps 0.25 s).
    """
    config = load_config(path)
    config = with_driver_options(config, connection=f"udpin:127.0.0.1:{port}", **driver_options)
    config = dataclasses.replace(
        config,
        service=dataclasses.replace(config.service, max_observation_age_s=observation_age_s),
        goal=PAPER_GOAL,  # the shipped files have none: they start idle
    )
    return faster(config) if fast else config


def open_arena(tmp_path: Path, yaw_rad: float, *, name: str = "open") -> Path:
    """An arena without obstacles, the rover at the origin heading ``yaw_rad``."""
    path = tmp_path / f"{name}.toml"
    path.write_text(
        f'name = "{name}"\n\n[start]\nx_m = 0.0\ny_m = 0.0\nyaw_rad = {yaw_rad!r}\n\n'
        "[goal]\nx_m = 100.0\ny_m = 0.0\ntolerance_m = 1.0\n"
    )
    return path


def with_arena(config: PlanarConfig, arena: Path) -> PlanarConfig:
    """``config`` with its simulated lidar in ``arena``."""
    assert config.ranges == "sim_lidar"
    return dataclasses.replace(
        config, ranges_options=dataclasses.replace(config.ranges_options, arena=arena)
    )


def mavlink_of(driver: Driver[Any, Any]) -> MavlinkDriver:
    """The MAVLink driver itself, also when a range source is joined to it."""
    base = driver.base if isinstance(driver, RangeComposedDriver) else driver
    assert isinstance(base, MavlinkDriver)
    return base


class ServiceThread:
    """The daemon's service on the real-time clock, on a thread of the test process."""

    def __init__(self, config: PlanarConfig, duration_s: float, *, log_path: Path | None = None):
        self.events: list[EventRecord] = []
        self._lock = threading.Lock()
        self.service = Service(
            config,
            MonotonicClock(),
            driver=create_driver(config),
            on_event=self._on_event,
            log_path=log_path,
        )
        self.result: RunResult | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(duration_s,), daemon=True)

    @property
    def driver(self) -> MavlinkDriver:
        """The service's MAVLink driver (the one in use: a reset may replace it)."""
        return mavlink_of(self.service.driver)

    def _on_event(self, event: EventRecord) -> None:
        with self._lock:
            self.events.append(event)

    def _run(self, duration_s: float) -> None:
        try:
            self.result = self.service.run(duration_s, hold_at_goal=False)
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread by join()
            self.error = exc

    def start(self) -> ServiceThread:
        """Start the loop."""
        self._thread.start()
        return self

    def event(self, kind: str, timeout_s: float, after: int = 0) -> EventRecord:
        """Wait for the first event of ``kind`` (among the events after the first ``after``)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                for event in self.events[after:]:
                    if event.kind == kind:
                        return event
            if not self._thread.is_alive():
                break
            time.sleep(0.02)
        raise AssertionError(f"no {kind!r} event; events: {self.events}, error: {self.error}")

    def kinds(self) -> list[str]:
        """The kinds of the events so far."""
        with self._lock:
            return [event.kind for event in self.events]

    def command(self, name: str, payload: bytes | None = None) -> dict[str, Any]:
        """An operator command, as ``cmd/...`` over Zenoh would give it; must be accepted."""
        ok, reply = self.service.desk.handle(name, payload)
        assert ok, reply
        return reply

    def stop(self) -> RunResult:
        """Stop the loop and return its result (re-raising what the thread raised)."""
        self.service.request_stop()
        self._thread.join(timeout=15.0)
        assert not self._thread.is_alive(), "service did not stop"
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result


def wait_for_motion(
    ap: Autopilot, run: ServiceThread, x_m: float, timeout_s: float = 10.0
) -> dict[str, Any]:
    """Wait until the rover is past ``x_m``; on a timeout, say what the daemon went through."""
    try:
        return ap.wait_for(f"x > {x_m}", lambda s: bool(s["x_m"] > x_m), timeout_s)
    except AssertionError as exc:
        raise AssertionError(
            f"{exc}; events: {run.events}; driver fault: {run.driver.fault!r}; "
            f"stats: {run.driver.stats}; error: {run.error!r}"
        ) from None


def settled(
    ap: Autopilot, key: str, quiet_s: float = 0.5, timeout_s: float = 10.0
) -> dict[str, Any]:
    """The emulator's status once ``status[key]`` (a counter) has not changed for ``quiet_s``.

    After a fault the daemon's last zero set-points may still be on their way (a loaded machine
    holds either process up): a check that nothing more arrives starts from here, not from a
    fixed sleep. A counter that never settles fails the wait, as it should.
    """
    deadline = time.monotonic() + timeout_s
    status = ap.status()
    since = time.monotonic()
    while time.monotonic() - since < quiet_s:
        if time.monotonic() > deadline:
            raise AssertionError(f"{key} still changing after {timeout_s} s: {status[key]}")
        time.sleep(0.05)
        now = ap.status()
        if now[key] != status[key]:
            status, since = now, time.monotonic()
    return status


def still(ap: Autopilot, seconds: float) -> float:
    """How far the rover moved over ``seconds``."""
    before = ap.status()
    time.sleep(seconds)
    after = ap.status()
    return math.hypot(after["x_m"] - before["x_m"], after["y_m"] - before["y_m"])


class RawCompanion:
    """A bare MAVLink peer listening where the emulator sends: what any companion is to it.

    For the tests of the emulator's own rules, with no nfdrive driver in between."""

    def __init__(self, port: int) -> None:
        from nfdrive.drivers.mavlink._pymavlink import DIALECT_NAME, mavutil

        self.conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=1,
            source_component=191,
            dialect=DIALECT_NAME,
        )

    def wait(self, kind: str, timeout_s: float = 10.0) -> Any:
        """The next message of ``kind`` from the autopilot."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=kind, blocking=True, timeout=0.1)
            if msg is not None:
                return msg
        raise AssertionError(f"no {kind} from the emulator within {timeout_s} s")

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG to the autopilot; its MAV_RESULT."""
        padded = (*params, *([0.0] * (7 - len(params))))
        self.conn.mav.command_long_send(1, 1, command, 0, *padded)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            ack = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if ack is not None and ack.command == command:
                return int(ack.result)
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def setpoint(self, frame: int, mask: int, vx: float, vy: float, yaw_rate: float) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED velocity set-point."""
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, 0.0, 0.0, 0.0, vx, vy, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate
        )

    def stream(
        self, seconds: float, frame: int, mask: int, vx: float, vy: float, yaw_rate: float
    ) -> None:
        """The same set-point at about 20 Hz for ``seconds`` (reading what comes meanwhile)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.setpoint(frame, mask, vx, vy, yaw_rate)
            self.conn.recv_match(blocking=True, timeout=0.05)

    def close(self) -> None:
        """Close the socket."""
        self.conn.close()
