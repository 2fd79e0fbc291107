"""The service config: one TOML file parsed once, at start-up, into frozen dataclasses.

Tables (see ``configs/default.toml`` for every key with its default)::

    [service]      robot_id, rate_hz, status_period_s, timeout_s, stall_timeout_s,
                   max_observation_age_s
    [robot]        radius_m and the speed, turn-rate and acceleration limits (RobotSpec)
    [controller]   PlanarParams; [controller.field] FieldParams; [controller.field.kernel]
    [plus]         PlusParams: opt in to the ``plus`` mode (default: the paper's controller)
    [driver]       name = "<registered driver>", and a table [driver.<name>] of its options;
                   optionally ranges = "<range source>" and [driver.<ranges>] (the scan from a
                   sensor beside the driver, e.g. a lidar beside a MAVLink base)
    [goal]         x_m, y_m, tolerance_m (optional: a simulated arena brings its own)
    [log]          path of an MCAP log (optional), queue_size
    [zenoh]        session mode, endpoints, publish rates, payload limit, authentication, ACL
    [workspace]    x_min_m, x_max_m, y_min_m, y_max_m: where cmd/goal may aim (optional)

Any problem is a :class:`ConfigError` naming the file, the key and what was expected.
``nfdrive router`` reads a file of one ``[zenoh]`` table, the same keys
(:func:`load_router_settings`).
"""

from __future__ import annotations

import dataclasses
import enum
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from nfdrive.control import ArmControlParams, PlanarParams
from nfdrive.control.planar_plus import PlusParams
from nfdrive.drivers.registry import load_driver, load_range_source
from nfdrive.errors import ConfigError, DriverInitializationError
from nfdrive.interfaces import Goal2D, RobotSpec, require
from nfdrive.interfaces_arm import ArmGoal
from nfdrive.io.zenoh_link import ZenohMode, ZenohSettings
from nfdrive.runtime.commands import Workspace
from nfdrive.runtime.schema import Where, parse_dataclass

DEFAULT_CONFIG_NAME = "default.toml"
_ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    """The loop and the service around it."""

    robot_id: str = "r1"
    #: Control rate of the loop.
    rate_hz: float = 50.0
    #: How often ``nfdrive run`` prints a status line.
    status_period_s: float = 1.0
    #: A virtual-clock run (``nfdrive sim``) gives up after this much simulated time.
    timeout_s: float = 600.0
    #: A virtual-clock run ends as "stopped" after standing still this long with no direction.
    stall_timeout_s: float = 20.0
    #: Observations older than this stop the robot (fault: stale data).
    max_observation_age_s: float = 0.25

    def __post_init__(self) -> None:
        require(
            bool(_ROBOT_ID.match(self.robot_id)),
            "robot_id",
            "1-64 characters of letters, digits, '_' or '-'",
            self.robot_id,
        )
        require(0.0 < self.rate_hz <= 2000.0, "rate_hz", "a rate in (0, 2000] Hz", self.rate_hz)
        for name in ("status_period_s", "timeout_s", "stall_timeout_s", "max_observation_age_s"):
            value = getattr(self, name)
            require(value > 0.0, name, "a positive time in seconds", value)

    @property
    def period_ns(self) -> int:
        """The loop period in nanoseconds."""
        return round(1e9 / self.rate_hz)


@dataclass(frozen=True, slots=True)
class LogConfig:
    """The MCAP recorder."""

    path: Path | None = None
    #: Records waiting for the writer thread; past this the real-time loop drops and counts.
    queue_size: int = 8192

    def __post_init__(self) -> None:
        require(self.queue_size >= 16, "queue_size", "an integer >= 16", self.queue_size)


@dataclass(frozen=True)
class Config:
    """A whole, validated service config."""

    #: The file it came from (for messages), or ``<embedded default>``.
    source: str
    #: The TOML text as given, recorded in the log.
    text: str
    service: ServiceConfig
    robot: RobotSpec
    controller: PlanarParams
    driver: str
    #: The driver's own options, parsed into its ``Config`` dataclass (None if it has none).
    driver_options: Any
    goal: Goal2D | None
    log: LogConfig
    zenoh: ZenohSettings
    #: Where ``cmd/goal`` may put a goal (None: the known world's extent, else unbounded).
    workspace: Workspace | None
    #: ``[plus]``: run the opt-in ``plus`` mode of the planar controller with these extensions
    #: (None: the paper's controller exactly as written, the default).
    plus: PlusParams | None = None
    #: ``[driver] ranges``: the range source whose scan joins the driver's (None: the driver's
    #: own scan only), and its options from ``[driver.<ranges>]``.
    ranges: str | None = None
    ranges_options: Any = None


@dataclass(frozen=True)
class ArmConfig:
    """A whole, validated config of an arm service (a driver whose ``controller_kind`` is
    ``"arm"``): no ``[robot]`` (the arm model comes with the driver), ``[controller]`` holds
    ``ArmControlParams``, ``[goal]`` is ``x_m, y_m, z_m, tolerance_m`` in the base frame."""

    source: str
    text: str
    service: ServiceConfig
    controller: ArmControlParams
    driver: str
    driver_options: Any
    goal: ArmGoal | None
    log: LogConfig


_TOP_KEYS = (
    "service",
    "robot",
    "controller",
    "plus",
    "driver",
    "goal",
    "log",
    "zenoh",
    "workspace",
)
_ARM_TOP_KEYS = ("service", "controller", "driver", "goal", "log")


def default_config_path() -> Path:
    """The embedded default config: the simulated robot in the paper's arena."""
    return Path(str(resources.files("nfdrive") / "configs" / DEFAULT_CONFIG_NAME))


def load_config(path: Path | None = None) -> Config:
    """Read and validate a mobile-base config (the embedded default when ``path`` is None)."""
    config = load_any_config(path)
    if not isinstance(config, Config):
        raise ConfigError(
            f"{config.source}: driver.name: expected a mobile-base driver here, "
            f"got the arm driver {config.driver!r}"
        )
    return config


def load_any_config(path: Path | None = None) -> Config | ArmConfig:
    """Read and validate a config of either kind, as its driver says."""
    source = path if path is not None else default_config_path()
    name = str(path) if path is not None else f"<embedded default> {source}"
    text = _read_text(source, name)
    return parse_config(text, name=name, base_dir=source.resolve().parent)


def _read_text(path: Path, name: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{name}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{name}: cannot read: {exc}") from None


def parse_config(text: str, *, name: str, base_dir: Path) -> Config | ArmConfig:
    """Validate config text; ``name`` appears in messages, ``base_dir`` anchors relative paths."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML: {exc}") from None
    return parse_table(table, name=name, base_dir=base_dir, text=text)


def parse_table(
    table: dict[str, Any], *, name: str, base_dir: Path, text: str = ""
) -> Config | ArmConfig:
    """Validate a config already read into tables (TOML's, or :func:`config_table`'s as a log
    carries it); ``text`` is what the config records as given."""
    where = Where(name, base_dir)
    if "driver" not in table:
        raise ConfigError(f'{name}: driver: missing key (a table with name = "sim" or another)')
    driver_name, driver_options, kind, ranges = _parse_driver(
        table["driver"], where.child("driver")
    )
    keys = _ARM_TOP_KEYS if kind == "arm" else _TOP_KEYS
    unknown = sorted(set(table) - set(keys))
    if unknown:
        raise ConfigError(f"{name}: {unknown[0]}: unknown key (expected one of: {', '.join(keys)})")
    goal = table.get("goal")
    if kind == "arm":
        if ranges is not None:
            raise ConfigError(f"{name}: driver.ranges: an arm driver takes no range source")
        return ArmConfig(
            source=name,
            text=text,
            service=parse_dataclass(
                ServiceConfig, table.get("service", {}), where.child("service")
            ),
            controller=parse_dataclass(
                ArmControlParams, table.get("controller", {}), where.child("controller")
            ),
            driver=driver_name,
            driver_options=driver_options,
            goal=None if goal is None else parse_dataclass(ArmGoal, goal, where.child("goal")),
            log=parse_dataclass(LogConfig, table.get("log", {}), where.child("log")),
        )
    if "robot" not in table:
        raise ConfigError(f"{name}: robot: missing key (the robot's radius and limits)")
    workspace = table.get("workspace")
    zenoh = parse_dataclass(ZenohSettings, table.get("zenoh", {}), where.child("zenoh"))
    if zenoh.daemons:
        raise ConfigError(
            f"{name}: zenoh.daemons: only for nfdrive router (the users that are daemons)"
        )
    return Config(
        source=name,
        text=text,
        service=parse_dataclass(ServiceConfig, table.get("service", {}), where.child("service")),
        robot=parse_dataclass(RobotSpec, table["robot"], where.child("robot")),
        controller=parse_dataclass(
            PlanarParams, table.get("controller", {}), where.child("controller")
        ),
        driver=driver_name,
        driver_options=driver_options,
        goal=None if goal is None else parse_dataclass(Goal2D, goal, where.child("goal")),
        log=parse_dataclass(LogConfig, table.get("log", {}), where.child("log")),
        zenoh=zenoh,
        workspace=None
        if workspace is None
        else parse_dataclass(Workspace, workspace, where.child("workspace")),
        plus=None
        if "plus" not in table
        else parse_dataclass(PlusParams, table["plus"], where.child("plus")),
        ranges=None if ranges is None else ranges[0],
        ranges_options=None if ranges is None else ranges[1],
    )


def _parse_driver(table: object, where: Where) -> tuple[str, Any, str, tuple[str, Any] | None]:
    """The driver's name, options and kind, and the range source's name and options."""
    if not isinstance(table, dict):
        raise where.error("a table with a name key", table)
    name = table.get("name")
    if not isinstance(name, str):
        raise where.child("name").error("the name of a registered driver", name)
    ranges = table.get("ranges")
    if ranges is not None and (not isinstance(ranges, str) or ranges == name):
        raise where.child("ranges").error("the name of a registered range source", ranges)
    extra = sorted(set(table) - {"name", name, "ranges", ranges})
    if extra:
        raise ConfigError(
            f"{where.file}: {where.child(extra[0]).key}: unknown key "
            f"(expected name, a table [{where.key}.{name}], and optionally ranges and its table)"
        )
    try:
        cls = load_driver(name)
    except DriverInitializationError as exc:
        raise ConfigError(f"{where.file}: {where.child('name').key}: {exc}") from None
    kind = str(getattr(cls, "controller_kind", "planar"))
    options = _parse_options(getattr(cls, "Config", None), table, name, where)
    source = None
    if ranges is not None:
        try:
            source_cls = load_range_source(ranges)
        except DriverInitializationError as exc:
            raise ConfigError(f"{where.file}: {where.child('ranges').key}: {exc}") from None
        source = (ranges, _parse_options(source_cls.Config, table, ranges, where))
    return name, options, kind, source


def _parse_options(options_cls: Any, table: dict[str, Any], name: str, where: Where) -> Any:
    if options_cls is None:
        if name in table:
            raise ConfigError(f"{where.file}: {where.child(name).key}: takes no options")
        return None
    return parse_dataclass(options_cls, table.get(name, {}), where.child(name))


#: Tables left out of :func:`config_table`: no input of the controller, and they may hold
#: credentials (Zenoh's user, password and key files) that have no place in a log.
_UNRECORDED = ("zenoh",)


def config_table(config: Config | ArmConfig) -> dict[str, Any]:
    """The parsed config as TOML-shaped tables, every default filled in and every override
    applied, paths absolute: what a run really used. :func:`parse_table` reads it back into an
    equal config (``[zenoh]`` left out, see ``_UNRECORDED``)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name in ("source", "text", "driver", "driver_options", "ranges", "ranges_options"):
            continue
        if f.name in _UNRECORDED or value is None:
            continue
        out[f.name] = _as_toml(value)
    driver: dict[str, Any] = {"name": config.driver}
    if config.driver_options is not None:
        driver[config.driver] = _as_toml(config.driver_options)
    ranges = getattr(config, "ranges", None)
    if ranges is not None:
        driver["ranges"] = ranges
        driver[ranges] = _as_toml(getattr(config, "ranges_options", None))
    out["driver"] = driver
    return out


def _as_toml(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: _as_toml(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.init and getattr(value, f.name) is not None
        }
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (tuple, list)):
        return [_as_toml(item) for item in value]
    return value


def with_driver_options(config: Config, **changes: Any) -> Config:
    """A copy of ``config`` with some driver options replaced (command-line overrides)."""
    if config.driver_options is None:
        raise ConfigError(f"{config.source}: driver.{config.driver}: driver takes no options")
    try:
        options = dataclasses.replace(config.driver_options, **changes)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{config.source}: driver.{config.driver}: {exc}") from None
    return dataclasses.replace(config, driver_options=options)


def load_router_settings(path: Path | None) -> ZenohSettings:
    """The ``[zenoh]`` table of a router's config file (the only table it may hold): the
    daemon's keys, in router mode; ``daemons`` names the users that are daemons, needed when
    ``operators`` or ``viewers`` turn the ACL on. None: a loopback router without access
    control."""
    base = ZenohSettings(mode=ZenohMode.ROUTER)
    if path is None:
        return base
    name = str(path)
    try:
        table = tomllib.loads(_read_text(path, name))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML: {exc}") from None
    unknown = sorted(set(table) - {"zenoh"})
    if unknown:
        raise ConfigError(f"{name}: {unknown[0]}: unknown key (a router's config has [zenoh] only)")
    where = Where(name, path.resolve().parent)
    settings = parse_dataclass(ZenohSettings, table.get("zenoh", {}), where.child("zenoh"), base)
    if settings.mode is not ZenohMode.ROUTER:
        raise ConfigError(
            f'{name}: zenoh.mode: expected "router" (or nothing), got "{settings.mode.value}"'
        )
    if (settings.operators or settings.viewers) and not settings.daemons:
        raise ConfigError(
            f"{name}: zenoh.daemons: expected the users that are daemons when operators or "
            "viewers are set (nobody else may publish or answer for a robot)"
        )
    return settings
