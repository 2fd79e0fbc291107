"""The ``nfdrive`` command line.

Exit codes: 0 success (``sim``: goal reached), 1 the run did not reach its goal (timeout,
collision, stopped, fault; ``replay`` without edits: the replay differs from the log), 2 bad
input (config, arena, log, arguments). The operator's commands (``goal``, ``stop``,
``resume``, ``estop``, ``reset``, ``status``, ``params``; :mod:`nfdrive.operate`): 0 done, 1
refused by the daemon, 2 bad input, 3 no daemon answered.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TypeVar

from nfdrive import __version__
from nfdrive.console import Console, banner, plan, setup_logging
from nfdrive.errors import ConfigError, DriverInitializationError, LogError
from nfdrive.kinds import planned_goal
from nfdrive.kinds.arm import ArmConfig
from nfdrive.operate import (
    PASSWORD_ENV,
    add_connection_options,
    open_client_session,
    positive_float,
    register,
)
from nfdrive.runtime.clock import MonotonicClock, VirtualClock
from nfdrive.runtime.config import (
    Config,
    load_any_config,
    load_router_settings,
    with_driver_options,
)
from nfdrive.runtime.sdnotify import SystemdNotifier
from nfdrive.runtime.service import Outcome, RunResult, Service

T = TypeVar("T")

EXIT_OK = 0
EXIT_NOT_REACHED = 1
EXIT_BAD_INPUT = 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:2] == ["bench", "nav"]:
        # The navigation benchmark parses its own options (its --help included).
        from nfdrive.navbench import main as nav_main

        return nav_main(words[2:])
    parser = _parser()
    args = parser.parse_args(words)
    if argv is None:  # the console script: the library's log records on stderr
        setup_logging()
    try:
        code: int = args.func(args)
    except (ConfigError, LogError, DriverInitializationError) as exc:
        print(f"nfdrive: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return code


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nfdrive", description="Neural-field robot motion control daemon."
    )
    parser.add_argument("--version", action="version", version=f"nfdrive {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run the daemon in real time")
    run.add_argument("config", nargs="?", type=Path, help="service config (default: embedded)")
    run.add_argument("--duration", type=positive_float, metavar="S", help="stop after S seconds")
    run.add_argument("--log", type=Path, metavar="PATH", help="record an MCAP log")
    run.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="Zenoh listen endpoint (repeat)"
    )
    run.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="Zenoh connect endpoint (repeat)"
    )
    run.add_argument("--no-zenoh", action="store_true", help="run without Zenoh")
    run.add_argument("--json", action="store_true", help="print the final summary as JSON")
    run.set_defaults(func=_cmd_run)

    monitor = sub.add_parser("monitor", help="live view of every robot reachable over Zenoh")
    monitor.add_argument("robots", nargs="*", metavar="ROBOT", help="only these robot ids")
    add_connection_options(monitor, robot=False)
    monitor.add_argument(
        "--password", help=f"Zenoh password (visible in ps: prefer ${PASSWORD_ENV})"
    )
    monitor.add_argument("--period", type=positive_float, default=1.0, help="refresh period, s")
    monitor.add_argument("--duration", type=positive_float, help="stop after S seconds")
    monitor.set_defaults(func=_cmd_monitor)

    router = sub.add_parser("router", help="run a Zenoh router for a fleet (loopback default)")
    router.add_argument(
        "config",
        nargs="?",
        type=Path,
        help="a file with a [zenoh] table: credentials, roles, daemons, TLS (default: none)",
    )
    router.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="listen endpoint (repeat)"
    )
    router.add_argument("--duration", type=positive_float, help="stop after S seconds")
    router.set_defaults(func=_cmd_router)

    sim = sub.add_parser("sim", help="run the service on the virtual clock until the outcome")
    sim.add_argument("config", nargs="?", type=Path, help="service config (default: embedded)")
    sim.add_argument("--arena", metavar="FILE[#INDEX]", help="arena file (and index in it)")
    sim.add_argument("--log", type=Path, metavar="PATH", help="record an MCAP log")
    sim.add_argument("--seed", type=int, help="random seed of the simulation")
    sim.add_argument("--timeout", type=positive_float, metavar="S", help="simulated time limit")
    sim.add_argument("--json", action="store_true", help="print the summary as JSON")
    sim.set_defaults(func=_cmd_sim)

    register(sub)

    check = sub.add_parser("check", help="validate a config and exit")
    check.add_argument("config", type=Path)
    check.set_defaults(func=_cmd_check)

    config = sub.add_parser("config", help="the effective config, or its JSON Schema")
    config_sub = config.add_subparsers(dest="config_command", required=True)
    show = config_sub.add_parser("show", help="the effective config, every default filled in")
    show.add_argument("config", nargs="?", type=Path, help="service config (default: embedded)")
    show.add_argument(
        "--show-secrets", action="store_true", help="print zenoh.password instead of hiding it"
    )
    show.set_defaults(func=_cmd_config_show)
    schema = config_sub.add_parser("schema", help="a JSON Schema of the service config")
    schema.set_defaults(func=_cmd_config_schema)

    analyze = sub.add_parser("analyze", help="draw the paper's figures and a summary from a log")
    analyze.add_argument("log", type=Path)
    analyze.add_argument("--out", type=Path, default=None, help="output folder (default: LOG.d)")
    analyze.set_defaults(func=_cmd_analyze)

    log = sub.add_parser("log", help="log utilities")
    log_sub = log.add_subparsers(dest="log_command", required=True)
    recover = log_sub.add_parser("recover", help="copy the readable part of a damaged log")
    recover.add_argument("src", type=Path)
    recover.add_argument("dst", type=Path)
    recover.set_defaults(func=_cmd_log_recover)

    _replay_parser(sub)

    bench = sub.add_parser(
        "bench",
        help="micro-benchmarks of the hot paths; 'bench nav ARENAS ...' for the navigation one",
    )
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    bench.add_argument("--json", type=Path, metavar="PATH", help="also write results as JSON")
    bench.set_defaults(func=_cmd_bench)
    bench_sub = bench.add_subparsers(dest="bench_command")
    bench_sub.add_parser(  # parsed by nfdrive.navbench itself, see main()
        "nav", help="success, time and collisions over arena files, per planner"
    )
    return parser


# -- run ------------------------------------------------------------------------------------------
def _cmd_run(args: argparse.Namespace) -> int:
    config = load_any_config(args.config)
    if args.listen or args.connect:
        zenoh_settings = _replace_checked(
            config.source,
            "zenoh",
            config.zenoh,
            listen=tuple(args.listen or config.zenoh.listen),
            connect=tuple(args.connect or config.zenoh.connect),
        )
        config = dataclasses.replace(config, zenoh=zenoh_settings)
    console = Console(sys.stdout, sys.stderr)
    service = Service(
        config,
        MonotonicClock(),
        log_path=args.log,
        on_status=console.status,
        on_event=console.event,
        zenoh=not args.no_zenoh,
        notifier=SystemdNotifier(),
    )
    console.opening = banner(
        config,
        log_path=service.telemetry.log_path,
        zenoh=service.use_zenoh,
        goal=planned_goal(config),
    )
    return _run_until_signal(service, args, console)


def _run_until_signal(service: Service, args: argparse.Namespace, console: Console) -> int:
    signalled: list[int] = []

    def stop(signum: int, frame: FrameType | None) -> None:
        del frame
        if not signalled:  # once: timeout(1) and a terminal's group both deliver SIGINT
            console.story(f"nfdrive: {signal.Signals(signum).name}: stopping")
        signalled.append(signum)
        service.request_stop()

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = service.run(args.duration)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(_summary_line(result), flush=True)
    if args.json:
        print(json.dumps(result.to_dict(), sort_keys=True), flush=True)
    return EXIT_OK if result.outcome in (Outcome.REACHED, Outcome.INTERRUPTED) else EXIT_NOT_REACHED


def _replace_checked(source: str, table: str, value: T, **changes: object) -> T:
    try:
        return dataclasses.replace(value, **changes)  # type: ignore[type-var]
    except ValueError as exc:
        raise ConfigError(f"{source} (command line): {table}.{exc}") from None


def _cmd_monitor(args: argparse.Namespace) -> int:
    from nfdrive.client import Fleet, format_fleet

    session = open_client_session(args, password=args.password)
    fleet = Fleet(session, args.robots)
    interactive = sys.stdout.isatty()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(args.period)  # noqa: TID251 - a terminal view, not the control loop
            table = format_fleet(fleet.robots())
            if interactive:
                print("\x1b[2J\x1b[H", end="")
            print(table, flush=True)
            if not interactive:
                print(flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        fleet.close()
        session.close()  # type: ignore[no-untyped-call]
    return EXIT_OK


def _cmd_router(args: argparse.Namespace) -> int:
    import zenoh

    from nfdrive.io.zenoh_access import router_acl
    from nfdrive.io.zenoh_link import session_config

    settings = load_router_settings(args.config)
    if args.listen:
        source = str(args.config) if args.config is not None else "<no config>"
        settings = _replace_checked(source, "zenoh", settings, listen=tuple(args.listen))
    acl = None
    if settings.operators or settings.viewers:
        acl = router_acl(settings.daemons, settings.operators, settings.viewers)
    try:
        session = zenoh.open(session_config(settings, acl))
    except zenoh.ZError as exc:
        listen = list(settings.listen)
        raise ConfigError(f"zenoh: cannot open the router (listen {listen}): {exc}") from None
    roles = "access control on" if acl is not None else "no access control"
    print(f"nfdrive router: listening on {list(settings.listen)}, {roles}", flush=True)
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda signum, frame: stop.set())
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        stop.wait(args.duration)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        session.close()  # type: ignore[no-untyped-call]
    return EXIT_OK


def _summary_line(result: RunResult) -> str:
    reach = (
        "goal not reached"
        if result.reach_time_s is None
        else f"reached in {result.reach_time_s:.2f} s"
    )
    return (
        f"{result.outcome.value}: {reach}, path {result.path_length_m:.2f} m, "
        f"min clearance {result.min_clearance_m:.2f} m, {result.ticks} ticks, "
        f"overruns {result.overruns}, {result.ticks_per_s:.0f} ticks/s"
        + (f", fault: {result.fault}" if result.fault else "")
    )


# -- sim ------------------------------------------------------------------------------------------
def _cmd_sim(args: argparse.Namespace) -> int:
    config = _sim_config(args, load_any_config(args.config))
    result = Service(config, VirtualClock(), log_path=args.log).run()
    if args.json:
        print(json.dumps(result.to_dict(), sort_keys=True))
    else:
        print(_summary_line(result))
    return EXIT_OK if result.outcome is Outcome.REACHED else EXIT_NOT_REACHED


def _sim_config(args: argparse.Namespace, config: Config) -> Config:
    from nfdrive.sim.arena import split_arena_ref

    if isinstance(config, ArmConfig):
        for flag, value in (("--arena", args.arena), ("--seed", args.seed)):
            if value is not None:
                raise ConfigError(f"{config.source}: {flag}: the arm scene has no such option")
    elif config.driver != "sim":
        raise ConfigError(
            f'{config.source}: driver.name: expected "sim" for nfdrive sim, got {config.driver!r}'
        )
    changes: dict[str, object] = {}
    if args.arena is not None:
        path, index = split_arena_ref(args.arena)
        changes.update(arena=path, arena_index=index)
    if args.seed is not None:
        changes["seed"] = args.seed
    if changes:
        config = with_driver_options(config, **changes)
    if args.timeout is not None:
        config = dataclasses.replace(
            config, service=dataclasses.replace(config.service, timeout_s=args.timeout)
        )
    return config


# -- the rest -------------------------------------------------------------------------------------
def _cmd_check(args: argparse.Namespace) -> int:
    from nfdrive.drivers.registry import load_driver

    config = load_any_config(args.config)  # the driver's own checks included
    describe = load_driver(config.driver).describe
    print(plan(config, planned_goal(config), describe(config.driver_options)))
    return EXIT_OK


#: What ``config show`` prints in place of a password (``--show-secrets`` prints it).
HIDDEN = "<hidden: nfdrive config show --show-secrets>"


def _cmd_config_show(args: argparse.Namespace) -> int:
    from nfdrive.runtime.config import config_table
    from nfdrive.schema import dump_toml

    config = load_any_config(args.config)
    table = config_table(config)
    zenoh = table.get("zenoh", {})
    if "password" in zenoh and not args.show_secrets:
        zenoh["password"] = HIDDEN
    header = (
        f"nfdrive config show: {config.source}\n"
        "The effective config: every key, defaults filled in, paths absolute."
    )
    print(dump_toml(table, header), end="")
    return EXIT_OK


def _cmd_config_schema(args: argparse.Namespace) -> int:
    from nfdrive.runtime.config import config_schema

    del args
    print(json.dumps(config_schema(), indent=2))
    return EXIT_OK


def _cmd_analyze(args: argparse.Namespace) -> int:
    from nfdrive.analysis import analyze

    out = args.out if args.out is not None else args.log.with_suffix(".d")
    summary = analyze(args.log, out)
    print(summary.to_json())
    print(f"figures and summary.json written to {out}", file=sys.stderr)
    return EXIT_OK


def _cmd_log_recover(args: argparse.Namespace) -> int:
    from nfdrive.io.mcap_read import recover_log

    report = recover_log(args.src, args.dst)
    topics = ", ".join(f"{topic} {n}" for topic, n in sorted(report.messages_per_topic.items()))
    print(
        f"{report.destination}: {report.messages} messages copied from {report.source} ({topics})"
    )
    if report.damaged_end:
        print(f"{report.source}: damaged end: {report.detail or 'not closed'}", file=sys.stderr)
    return EXIT_OK


# -- replay ---------------------------------------------------------------------------------------
def _replay_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    replay = sub.add_parser(
        "replay",
        help="feed a log's observations to the controller again: bit-exact, or what-if",
        description="Replay a log through the controller the service runs, with the log's own "
        "settings (bit-exact) or edited ones (open loop: what it would have commanded on "
        "exactly these observations). A folder or several files are the pieces of a split "
        "log; a log cut short is recovered first.",
    )
    replay.add_argument("log", nargs="+", type=Path, help="log file(s) or a folder of pieces")
    replay.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="sets",
        help="change a setting, e.g. controller.target_gain=3 (repeat)",
    )
    replay.add_argument("--planner", metavar="NAME", help="paper or plus")
    replay.add_argument("--out", type=Path, help="output folder (default: LOG.replay.d)")
    replay.add_argument("--json", action="store_true", help="print the summary as JSON")
    replay.add_argument(
        "--resim-from",
        type=int,
        metavar="TICK",
        help="closed loop (simulator logs): simulate again with the edited controller from TICK",
    )
    replay.set_defaults(func=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    from nfdrive.replay.config import Edits, parse_set
    from nfdrive.replay.run import replay, summary_line

    edits = Edits(tuple(parse_set(text) for text in args.sets), args.planner)
    first = args.log[0]
    out = args.out if args.out is not None else first.with_name(first.name + ".replay.d")
    if args.resim_from is not None:
        from nfdrive.replay.resim import resimulate

        summary = resimulate(args.log, out, edits, args.resim_from)
    else:
        summary = replay(args.log, out, edits)
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(summary_line(summary))
    print(f"replay summary and figures written to {out}", file=sys.stderr)
    if edits.any or args.resim_from is not None:
        return EXIT_OK
    return EXIT_OK if summary["agrees"] else EXIT_NOT_REACHED


def _cmd_bench(args: argparse.Namespace) -> int:
    from nfdrive.bench import run_benchmarks

    run_benchmarks(quick=args.quick, json_path=args.json)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
