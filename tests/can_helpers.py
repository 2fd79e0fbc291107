"""Shared pieces of the CAN tests: buses, the emulated base and the driver wired together, the
registry entries of the CAN drivers, and a check that no test leaks an open bus.

Every test gets its own ``virtual`` channel name, so tests cannot hear each other. With
``NFDRIVE_TEST_CAN_CHANNEL=vcan0`` the parametrized tests also run on SocketCAN ``vcan0``:
``tools/vcan-vm run -- ...`` provides it, on this kernel or in a small virtual machine.

In a machine that qemu emulates in software (``tools/vcan-vm`` sets ``NFDRIVE_VCAN_VM=tcg``
there) Python runs 10 to 50 times slower, so the SocketCAN runs dilate time by
:data:`TIME_SCALE`: rates are divided by it, periods and timeouts multiplied, and every timing
relation a test checks holds as at full speed. ``NFDRIVE_TEST_CAN_TIME_SCALE`` overrides it.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import re
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import can
import can.broadcastmanager
import can.interfaces.virtual
import pytest

from nfdrive.drivers.can import CanBaseConfig, CanBaseDriver
from nfdrive.interfaces import RobotSpec
from nfdrive.io.messages import EventRecord
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.runtime.config import load_config
from nfdrive.sim.arena import Arena, load_arena
from nfdrive.sim.emulators.can_devices import EmulatedBase

REPO = Path(__file__).resolve().parents[1]
CAN_BASE_CONFIG = REPO / "configs" / "can_base.toml"
CAN_ARM_CONFIG = REPO / "configs" / "can_arm.toml"
PAPER_ARENA = REPO / "configs" / "arenas" / "paper_fig2.toml"
CHANNEL_ENV = "NFDRIVE_TEST_CAN_CHANNEL"
VCAN_REASON = f"SocketCAN vcan0 tests run only with {CHANNEL_ENV}=vcan0 (see tools/vcan-vm)"


def _time_scale() -> float:
    text = os.environ.get("NFDRIVE_TEST_CAN_TIME_SCALE")
    if text is None:
        return 8.0 if os.environ.get("NFDRIVE_VCAN_VM") == "tcg" else 1.0
    scale = float(text)
    if not 1.0 <= scale <= 100.0:
        raise ValueError(f"NFDRIVE_TEST_CAN_TIME_SCALE: expected 1 to 100, got {text}")
    return scale


#: How much slower time runs in the SocketCAN tests (1 but in an emulated machine).
TIME_SCALE = _time_scale()

_counter = itertools.count()
_Settings = TypeVar("_Settings")

#: ``(interface, channel)`` for parametrized tests: always virtual, vcan0 when asked for.
BUSES = [
    pytest.param("virtual", id="virtual"),
    pytest.param(
        "socketcan",
        id="vcan0",
        marks=pytest.mark.skipif(os.environ.get(CHANNEL_ENV) != "vcan0", reason=VCAN_REASON),
    ),
]


def fresh_channel(interface: str) -> str:
    """A channel no other test uses (virtual), or vcan0."""
    if interface == "virtual":
        return f"nfdrive-test-{os.getpid()}-{next(_counter)}"
    return "vcan0"


def dilated(settings: _Settings, interface: str) -> _Settings:
    """``settings`` (a dataclass) with time dilated on SocketCAN: ``*_s`` fields times
    :data:`TIME_SCALE`, ``*_hz`` fields divided by it. The virtual bus keeps full speed."""
    scale = time_scale(interface)
    if scale == 1.0:
        return settings
    changes: dict[str, float] = {}
    for field in dataclasses.fields(settings):  # type: ignore[arg-type]
        value = getattr(settings, field.name)
        if isinstance(value, float) and field.name.endswith("_s"):
            changes[field.name] = value * scale
        elif isinstance(value, float) and field.name.endswith("_hz"):
            changes[field.name] = value / scale
    return dataclasses.replace(settings, **changes)  # type: ignore[type-var]


def time_scale(interface: str) -> float:
    """:data:`TIME_SCALE` on SocketCAN; 1 on the virtual bus, which always runs at full speed."""
    return 1.0 if interface == "virtual" else TIME_SCALE


def _open_virtual_channels() -> set[Any]:
    with can.interfaces.virtual.channels_lock:
        return set(can.interfaces.virtual.channels)


@pytest.fixture(autouse=True)
def no_leaked_buses() -> Iterator[None]:
    """Fail a test that leaves a virtual bus open (python-can's own habit)."""
    before = _open_virtual_channels()
    yield
    deadline = time.monotonic() + 2.0
    leaked = _open_virtual_channels() - before
    while leaked and time.monotonic() < deadline:
        threading.Event().wait(0.01)
        leaked = _open_virtual_channels() - before
    if leaked:
        pytest.fail(f"test left CAN buses open on {sorted(map(str, leaked))}")


#: The target of the paper's arena: the shipped hardware configs start idle without it.
PAPER_GOAL = load_arena(PAPER_ARENA).goal


def base_config(**changes: Any) -> PlanarConfig:
    """``configs/can_base.toml`` with driver options replaced, and the paper's goal (the
    shipped file has none: it starts idle)."""
    config = dataclasses.replace(load_config(CAN_BASE_CONFIG), goal=PAPER_GOAL)
    if changes:
        options = dataclasses.replace(config.driver_options, **changes)
        config = dataclasses.replace(config, driver_options=options)
    return config


def fast(config: PlanarConfig, speed_mps: float = 15.0) -> PlanarConfig:
    """The same robot three times as fast (the arena unchanged), to keep real-time tests short:
    it accelerates to full speed in a second and brakes from it as fast as the shipped one."""
    factor = speed_mps / config.robot.max_linear_mps
    robot = dataclasses.replace(
        config.robot, max_linear_mps=speed_mps, max_linear_accel_mps2=speed_mps
    )
    controller = dataclasses.replace(config.controller, cruise_speed_mps=speed_mps)
    options: CanBaseConfig = config.driver_options
    if options.stop_decel_mps2 is not None:
        options = dataclasses.replace(options, stop_decel_mps2=options.stop_decel_mps2 * factor)
    return dataclasses.replace(config, robot=robot, controller=controller, driver_options=options)


@dataclass
class Rig:
    """An emulated base and a driver for it on one channel; both closed by :func:`rig`."""

    base: EmulatedBase
    driver: CanBaseDriver
    config: PlanarConfig
    driver_bus: can.BusABC | None
    #: The base's true forward speed when a test broke something (see test_can_faults).
    speed_at_break_mps: float = math.nan

    @property
    def options(self) -> CanBaseConfig:
        """The driver's options."""
        options: CanBaseConfig = self.config.driver_options
        return options


@contextmanager
def rig(
    config: PlanarConfig,
    interface: str = "virtual",
    *,
    arena: Arena | None = None,
    wrap_bus: Callable[[can.BusABC], can.BusABC] | None = None,
    ring_rate_hz: float = 25.0,
    emulator_eds: Path | None = None,
) -> Iterator[Rig]:
    """Start the emulated base, then build (not configure) the driver; close both after.
    ``emulator_eds``: the emulated drives' object dictionary, if not the driver's."""
    channel = fresh_channel(interface)
    options = dataclasses.replace(config.driver_options, interface=interface, channel=channel)
    options = dilated(options, interface)
    service = dilated(config.service, interface)
    config = dataclasses.replace(config, driver_options=options, service=service)
    world = arena if arena is not None else load_arena(PAPER_ARENA)
    emulator_bus = can.Bus(interface=interface, channel=channel)
    scale = time_scale(interface)
    base = EmulatedBase(
        options,
        world,
        config.robot.radius_m,
        bus=emulator_bus,
        ring_rate_hz=ring_rate_hz / scale,
        physics_period_s=EmulatedBase.PHYSICS_PERIOD_S * scale,
        eds=emulator_eds,
    )
    driver_bus: can.BusABC | None = None
    try:
        base.start()
        if wrap_bus is not None:
            driver_bus = wrap_bus(can.Bus(interface=interface, channel=channel))
        driver = CanBaseDriver(options, config.robot, bus=driver_bus)
        try:
            yield Rig(base, driver, config, driver_bus)
        finally:
            driver.close()
    finally:
        try:
            if driver_bus is not None:
                driver_bus.shutdown()
        finally:
            base.close()
    assert base.thread_error is None, f"emulator thread failed: {base.thread_error!r}"


@contextmanager
def after_loop_start(
    delay_s: float, action: Callable[[], None], also: Callable[[EventRecord], None] | None = None
) -> Iterator[Callable[[EventRecord], None]]:
    """An ``on_event`` for a service that runs ``action`` ``delay_s`` after its loop starts
    (the start event: a slow start-up on a loaded machine does not eat into the time before
    it), on a timer that is cancelled on exit; ``also`` sees every event first."""
    timer = threading.Timer(delay_s, action)

    def on_event(event: EventRecord) -> None:
        if also is not None:
            also(event)
        if event.kind == "start":
            timer.start()

    try:
        yield on_event
    finally:
        timer.cancel()
        if timer.is_alive():
            timer.join()


def wait_until(
    what: str,
    ready: Callable[[], bool],
    timeout_s: float = 5.0,
    seen: Callable[[], object] | None = None,
) -> None:
    """Poll ``ready`` until it holds, or fail naming ``what`` (and what ``seen`` returns then).
    ``timeout_s`` is multiplied by TIME_SCALE: in an emulated machine everything is slower,
    the virtual bus's tests too."""
    deadline = time.monotonic() + timeout_s * TIME_SCALE
    while not ready():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}" + ("" if seen is None else f": {seen()}"))
        threading.Event().wait(0.005)


class Sniffer:
    """Every frame on a channel, read on its own thread as it comes: a SocketCAN socket holds
    only a few hundred frames, fewer than a start-up's SDO traffic. Use as a context manager."""

    def __init__(self, interface: str, channel: str) -> None:
        self.bus = can.Bus(interface=interface, channel=channel)
        self._lock = threading.Lock()
        self._frames: list[can.Message] = []
        self._notifier = can.Notifier(self.bus, [self._on_frame], timeout=0.05)

    def _on_frame(self, msg: can.Message) -> None:
        with self._lock:
            self._frames.append(msg)

    def frames(self) -> list[can.Message]:
        """Everything received so far, in order."""
        with self._lock:
            return list(self._frames)

    def wait_for(
        self,
        ids: Callable[[int], bool],
        count: int,
        timeout_s: float,
        starting: Callable[[can.Message], bool],
    ) -> list[can.Message]:
        """From the first frame ``starting`` accepts on, the first ``count`` frames whose
        identifier ``ids`` accepts (timeout times TIME_SCALE); fewer if they do not come."""
        deadline = time.monotonic() + timeout_s * TIME_SCALE
        while True:
            frames = self.frames()
            start = next((k for k, m in enumerate(frames) if starting(m)), len(frames))
            found = [m for m in frames[start:] if ids(m.arbitration_id)][:count]
            if len(found) == count or time.monotonic() > deadline:
                return found
            threading.Event().wait(0.005)

    def __enter__(self) -> Sniffer:
        return self

    def __exit__(self, *exc: object) -> None:
        self._notifier.stop()
        self.bus.shutdown()


class FlakyBus(can.BusABC):
    """A bus that forwards to another and fails on demand: sends that time out, a bus state,
    or death (:meth:`die`)."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.fail_sends = False
        self.fail_ids: set[int] = set()  # frames with these identifiers time out
        self.reported_state = can.BusState.ACTIVE
        self.dead = threading.Event()
        self.channel_info = f"flaky {inner.channel_info}"
        super().__init__(channel="flaky")

    def die(self) -> None:
        """The process owning this bus is killed (SIGKILL): from now on every frame of it stops
        at once, periodic ones (its heartbeat) included, and it hears nothing; no code of it
        runs on the bus again."""
        self.dead.set()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.dead.is_set():
            return
        if self.fail_sends or msg.arbitration_id in self.fail_ids:
            raise can.CanOperationError("Transmit buffer full (send timed out)")
        self.inner.send(msg, timeout)

    def _send_periodic_internal(
        self,
        msgs: can.Message | Sequence[can.Message],
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> can.broadcastmanager.CyclicSendTaskABC:
        # Periodic frames (the master's heartbeat) fail like the others while the bus fails,
        # and come back with it, as from a controller's own periodic buffer.
        return can.broadcastmanager.ThreadBasedCyclicSendTask(
            self,
            threading.Lock(),
            msgs,
            period,
            duration,
            on_error=lambda exc: True,
            autostart=autostart,
            modifier_callback=modifier_callback,
        )

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.dead.is_set():
            threading.Event().wait(0.01 if timeout is None else timeout)  # nothing, in time
            return None, False
        return self.inner.recv(timeout), False

    @property
    def state(self) -> can.BusState:
        return self.reported_state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.reported_state = new_state

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def robot_spec(config: PlanarConfig) -> RobotSpec:
    """The config's robot."""
    return config.robot


def eds_without(tmp_path: Path, *indices: int) -> Path:
    """The shipped EDS without some objects: a drive that lacks them."""
    text = (REPO / "configs" / "cia402_drive.eds").read_text(encoding="utf-8")
    names = {f"{index:04X}" for index in indices}
    kept = [
        section
        for section in re.split(r"(?m)^(?=\[)", text)
        if section.split("]")[0].lstrip("[")[:4] not in names
    ]
    text = "".join(kept)
    listing = text.split("[OptionalObjects]")[1].split("[")[0]
    listed = re.findall(r"(?m)^\d+=0x([0-9A-F]{4})$", listing)
    optional = [index for index in listed if index not in names]
    entries = "".join(f"{n}=0x{index}\n" for n, index in enumerate(optional, 1))
    block = f"[OptionalObjects]\nSupportedObjects={len(optional)}\n{entries}\n"
    text = re.sub(r"(?ms)^\[OptionalObjects\].*?(?=^\[)", block, text)
    path = tmp_path / "cia402_lacking.eds"
    path.write_text(text, encoding="utf-8")
    return path


def toml_text(table: dict[str, Any], prefix: str = "") -> str:
    """A TOML document of nested tables of scalars and lists of scalars (a config to start the
    daemon with)."""
    lines = [f"[{prefix}]"] if prefix else []
    nested = []
    for key, value in table.items():
        if isinstance(value, dict):
            nested.append((key, value))
        elif isinstance(value, bool):
            lines.append(f"{key} = {'true' if value else 'false'}")
        else:
            lines.append(f"{key} = {json.dumps(value)}")
    text = "\n".join(lines) + "\n"
    for key, value in nested:
        text += "\n" + toml_text(value, f"{prefix}.{key}" if prefix else key)
    return text
