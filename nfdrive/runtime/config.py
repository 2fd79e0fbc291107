"""The service config: one TOML file parsed once, at start-up, into frozen dataclasses.

Tables every config has (see ``configs/default.toml`` for every key with its default)::

    [service]      robot_id, rate_hz, status_period_s, timeout_s, stall_timeout_s,
                   max_observation_age_s
    [controller]   the kind's controller parameters
    [driver]       name = "<registered driver>", and a table [driver.<name>] of its options
    [goal]         the kind's goal (optional: else the driver's world's; with neither, as on
                   hardware, the service starts idle and waits for cmd/goal)
    [log]          path of an MCAP log (optional), queue_size, max_bytes and max_duration_s
                   (split the log into pieces: run.mcap, run.1.mcap, ...)
    [zenoh]        session mode, endpoints, publish rates, payload limit, authentication, ACL
    [foxglove]     listen = "127.0.0.1:8765": serve a live view (Foxglove WebSocket) on
                   loopback, off by default

The driver's class says the robot kind (a mobile base, an arm), and the kind parses the rest:
a mobile base's ``[robot]``, ``[plus]``, ``[workspace]`` and range source
(:mod:`nfdrive.kinds.planar`), an arm's goal and controller (:mod:`nfdrive.kinds.arm`). Then
the driver checks its options against the loop (``check_config``). Any problem is a
:class:`ConfigError` naming the file, the key and what was expected. ``nfdrive router`` reads a
file of one ``[zenoh]`` table, the same keys (:func:`load_router_settings`).
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from nfdrive.drivers.base import Driver, DriverContext
from nfdrive.drivers.registry import (
    available_drivers,
    available_range_sources,
    load_driver,
    load_range_source,
)
from nfdrive.errors import ConfigError, DriverInitializationError
from nfdrive.interfaces import RobotSpec, require
from nfdrive.io.live import loopback_address
from nfdrive.io.zenoh_link import ZenohMode, ZenohSettings
from nfdrive.resources import config_file
from nfdrive.schema import (
    Where,
    json_schema,
    parse_dataclass,
    parse_toml,
    read_text,
    read_toml,
    unparse_dataclass,
)

if TYPE_CHECKING:
    from nfdrive.kinds.planar import PlanarConfig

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
    #: SCHED_FIFO priority (1-99) of the real-time loop's thread, as ros2_control's controller
    #: manager runs its update thread (``thread_priority``); 0: the normal scheduler.
    realtime_priority: int = 0

    def __post_init__(self) -> None:
        require(
            bool(_ROBOT_ID.match(self.robot_id)),
            "robot_id",
            "1-64 characters of letters, digits, '_' or '-'",
            self.robot_id,
        )
        require(0.0 < self.rate_hz <= 2000.0, "rate_hz", "a rate in (0, 2000] Hz", self.rate_hz)
        require(
            0 <= self.realtime_priority <= 99,
            "realtime_priority",
            "a SCHED_FIFO priority 1-99, or 0 for the normal scheduler",
            self.realtime_priority,
        )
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
    #: Split the log into a new piece once one holds this many bytes (None: never).
    max_bytes: int | None = None
    #: Split the log into a new piece once one covers this long a run (None: never).
    max_duration_s: float | None = None

    def __post_init__(self) -> None:
        require(self.queue_size >= 16, "queue_size", "an integer >= 16", self.queue_size)
        require(
            self.max_bytes is None or self.max_bytes >= MIN_LOG_PIECE_BYTES,
            "max_bytes",
            f"an integer >= {MIN_LOG_PIECE_BYTES} (a piece holds at least a chunk)",
            self.max_bytes,
        )
        require(
            self.max_duration_s is None or self.max_duration_s >= 1.0,
            "max_duration_s",
            "a duration >= 1 s",
            self.max_duration_s,
        )


#: The smallest ``[log] max_bytes``: one MCAP chunk (the recorder's default chunk size).
MIN_LOG_PIECE_BYTES = 1024 * 1024


@dataclass(frozen=True, slots=True)
class FoxgloveConfig:
    """The live view: a Foxglove WebSocket server (nfdrive.io.live) with the log's channels."""

    #: ``"127.0.0.1:8765"``: serve on this loopback address (port 0: any free port); None: off.
    listen: str | None = None

    def __post_init__(self) -> None:
        if self.listen is not None:
            try:
                loopback_address(self.listen)
            except ValueError as exc:
                raise ValueError(f"listen: {exc} (the live view serves loopback only)") from None


@dataclass(frozen=True, kw_only=True)
class Config:
    """A whole, validated config: what every robot kind's has (each kind's config adds its own
    tables: :class:`~nfdrive.kinds.planar.PlanarConfig`, :class:`~nfdrive.kinds.arm.ArmConfig`).
    """

    #: The file it came from (for messages), or ``<embedded default>``.
    source: str
    #: The TOML text as given, recorded in the log.
    text: str
    service: ServiceConfig
    driver: str
    #: The driver's own options, parsed into its ``Config`` dataclass (None if it has none).
    driver_options: Any
    log: LogConfig
    zenoh: ZenohSettings
    #: ``[foxglove]``: the live view (off by default).
    foxglove: FoxgloveConfig = FoxgloveConfig()

    @property
    def driven_robot(self) -> RobotSpec | None:
        """The robot a mobile base's driver is built with (its ``[robot]``); None here."""
        return None

    @property
    def range_source(self) -> tuple[str, Any] | None:
        """``[driver] ranges``: the range source joined to the driver and its options, if any
        (only a mobile base takes one)."""
        return None

    def driver_context(self, name: str | None = None) -> DriverContext:
        """What the driver (or the range source ``name``) is built and checked with: the
        loop's period and the driven robot, and the key that names its options."""
        return DriverContext(
            period_ns=self.service.period_ns,
            robot=self.driven_robot,
            source=self.source,
            key=f"driver.{name or self.driver}",
        )


#: The tables every config may have; each kind adds its own (``robot``, ``workspace``, ...).
COMMON_TABLES = ("service", "controller", "driver", "goal", "log", "zenoh", "foxglove")


def default_config_path() -> Path:
    """The embedded default config: the simulated robot in the paper's arena."""
    return config_file(DEFAULT_CONFIG_NAME)


def load_config(path: Path | None = None) -> PlanarConfig:
    """Read and validate a mobile-base config (the embedded default when ``path`` is None)."""
    from nfdrive.kinds.planar import PlanarConfig

    config = load_any_config(path)
    if not isinstance(config, PlanarConfig):
        raise ConfigError(
            f"{config.source}: driver.name: expected a mobile-base driver here, "
            f"got the arm driver {config.driver!r}"
        )
    return config


def load_any_config(path: Path | None = None) -> Config:
    """Read and validate a config of any kind, as its driver says."""
    source = path if path is not None else default_config_path()
    name = str(path) if path is not None else f"<embedded default> {source}"
    text = read_text(source, name)
    return parse_config(text, name=name, base_dir=source.resolve().parent)


def parse_config(text: str, *, name: str, base_dir: Path) -> Config:
    """Validate config text; ``name`` appears in messages, ``base_dir`` anchors relative paths."""
    return parse_table(parse_toml(text, name), name=name, base_dir=base_dir, text=text)


def parse_table(table: dict[str, Any], *, name: str, base_dir: Path, text: str = "") -> Config:
    """Validate a config already read into tables (TOML's, or :func:`config_table`'s as a log
    carries it); ``text`` is what the config records as given.

    The driver's class says the kind (:func:`nfdrive.kinds.kind_for_driver`), and the kind
    parses the rest; then the driver checks its options against the loop.
    """
    from nfdrive.kinds import kind_for_driver
    from nfdrive.runtime.kind import ConfigTables

    where = Where(name, base_dir)
    if "driver" not in table:
        raise ConfigError(f'{name}: driver: missing key (a table with name = "sim" or another)')
    driver_name, driver_cls, driver_options, ranges = _parse_driver(
        table["driver"], where.child("driver")
    )
    kind = kind_for_driver(driver_cls)
    keys = (*COMMON_TABLES, *kind.tables)
    unknown = sorted(set(table) - set(keys))
    if unknown:
        raise ConfigError(f"{name}: {unknown[0]}: unknown key (expected one of: {', '.join(keys)})")
    zenoh = parse_dataclass(ZenohSettings, table.get("zenoh", {}), where.child("zenoh"))
    if zenoh.daemons:
        raise ConfigError(
            f"{name}: zenoh.daemons: only for nfdrive router (the users that are daemons)"
        )
    common: dict[str, Any] = {
        "source": name,
        "text": text,
        "service": parse_dataclass(ServiceConfig, table.get("service", {}), where.child("service")),
        "driver": driver_name,
        "driver_options": driver_options,
        "log": parse_dataclass(LogConfig, table.get("log", {}), where.child("log")),
        "foxglove": parse_dataclass(
            FoxgloveConfig, table.get("foxglove", {}), where.child("foxglove")
        ),
        "zenoh": zenoh,
    }
    config: Config = kind.parse_config(ConfigTables(table, where, common, ranges))
    check_driver(config)
    return config


def check_driver(config: Config) -> None:
    """The driver's (and range source's) own checks of their options against the loop:
    ConfigError naming the file and the key."""
    load_driver(config.driver).check_config(config.driver_options, config.driver_context())
    if config.range_source is not None:
        name, options = config.range_source
        load_range_source(name).check_config(options, config.driver_context(name))


def _parse_driver(
    table: object, where: Where
) -> tuple[str, type[Driver[Any, Any]], Any, tuple[str, Any] | None]:
    """The driver's name, class and options, and the range source's name and options."""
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
    options = _parse_options(cls.Config, table, name, where)
    source = None
    if ranges is not None:
        try:
            source_cls = load_range_source(ranges)
        except DriverInitializationError as exc:
            raise ConfigError(f"{where.file}: {where.child('ranges').key}: {exc}") from None
        source = (ranges, _parse_options(source_cls.Config, table, ranges, where))
    return name, cls, options, source


def _parse_options(options_cls: Any, table: dict[str, Any], name: str, where: Where) -> Any:
    if options_cls is None:
        if name in table:
            raise ConfigError(f"{where.file}: {where.child(name).key}: takes no options")
        return None
    return parse_dataclass(options_cls, table.get(name, {}), where.child(name))


AnyConfig = TypeVar("AnyConfig", bound=Config)


def with_driver_options(config: AnyConfig, **changes: Any) -> AnyConfig:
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
    table = read_toml(path, name)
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


# -- nfdrive config show / schema ----------------------------------------------------------------
#: Tables a log's run header leaves out of the effective config: no input of the controller,
#: and they may hold credentials (Zenoh's user, password and key files) that have no place in
#: a log.
UNRECORDED_TABLES = ("zenoh",)


def config_table(config: Config, *, for_log: bool = False) -> dict[str, Any]:
    """The effective config as a table, every default filled in and every override applied,
    paths absolute (``nfdrive config show``, and with ``for_log`` the run header's
    ``effective_config`` without :data:`UNRECORDED_TABLES`, which replay builds its
    controller from): parsed again (:func:`parse_table`), it gives the same config."""
    from nfdrive.kinds import kind_for_config

    table: dict[str, Any] = {}
    for name in (*COMMON_TABLES, *kind_for_config(config).tables):
        if for_log and name in UNRECORDED_TABLES:
            continue
        if name == "driver":
            driver: dict[str, Any] = {"name": config.driver}
            if config.driver_options is not None:
                driver[config.driver] = unparse_dataclass(config.driver_options)
            if config.range_source is not None:
                source, options = config.range_source
                driver["ranges"] = source
                if options is not None:
                    driver[source] = unparse_dataclass(options)
            table["driver"] = driver
        elif (value := getattr(config, name)) is not None:
            table[name] = unparse_dataclass(value)
    return table


def config_schema() -> dict[str, Any]:
    """A JSON Schema of a service config (``nfdrive config schema``), derived from the
    dataclasses: one variant per robot kind, each registered driver of that kind with its own
    options table (and, for a kind that takes one, the range sources)."""
    from nfdrive.kinds import kind_for_driver, kinds

    sources = {}
    for source in available_range_sources():
        source_options = load_range_source(source).Config
        if source_options is not None:  # one without options takes no table
            sources[source] = source_options
    variants: dict[str, list[dict[str, Any]]] = {kind.name: [] for kind in kinds()}
    for name in available_drivers():
        cls = load_driver(name)
        kind = kind_for_driver(cls)
        properties: dict[str, Any] = {"name": {"const": name}}
        if cls.Config is not None:
            properties[name] = json_schema(cls.Config, title=f"driver.{name}")
        if _takes_ranges(kind.config_type):
            properties["ranges"] = {"enum": sorted(set(available_range_sources()) - {name})}
            for source, source_options in sources.items():
                properties[source] = json_schema(source_options, title=f"driver.{source}")
        variants[kind.name].append(
            {
                "type": "object",
                "properties": properties,
                "required": ["name"],
                "additionalProperties": False,
            }
        )
    one_of = []
    for kind in kinds():
        hints = typing.get_type_hints(kind.config_type)
        tables: dict[str, Any] = {}
        required = ["driver"]
        for name in (*COMMON_TABLES, *kind.tables):
            if name == "driver":
                tables[name] = {"oneOf": variants[kind.name]}
                continue
            args = [a for a in typing.get_args(hints[name]) if a is not type(None)]
            tables[name] = json_schema(args[0] if args else hints[name])
            if name in kind.tables and not args:  # a kind's own table that is not optional
                required.append(name)
        one_of.append(
            {
                "type": "object",
                "title": f"a config of the {kind.name} kind",
                "properties": tables,
                "required": required,
                "additionalProperties": False,
            }
        )
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "nfdrive service config",
        "description": (
            "Derived from nfdrive's config dataclasses (nfdrive config schema). Types, keys "
            "and defaults; value ranges are checked by nfdrive check."
        ),
        "oneOf": one_of,
    }


def _takes_ranges(config_type: type[Config]) -> bool:
    """Whether a kind's config joins a range source to its driver (``[driver] ranges``)."""
    return any(field.name == "ranges" for field in dataclasses.fields(config_type))
