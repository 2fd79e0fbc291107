"""The ``nfdrive`` command line.

Exit codes: 0 success (``sim``: goal reached), 1 the run did not reach its goal (timeout,
collision, stopped, fault; ``replay`` without edits: the replay differs from the log), 2 bad
input (config, arena, log, arguments).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TypeVar

from nfdrive import __version__
from nfdrive.drivers import load_driver
from nfdrive.drivers.registry import load_range_source
from nfdrive.errors import ConfigError, DriverInitializationError, LogError
from nfdrive.io.messages import EventRecord
from nfdrive.runtime.arm_service import ArmService
from nfdrive.runtime.clock import MonotonicClock, VirtualClock
from nfdrive.runtime.config import (
    ArmConfig,
    Config,
    load_any_config,
    load_router_settings,
    with_driver_options,
)
from nfdrive.runtime.sdnotify import SystemdNotifier
from nfdrive.runtime.service import Outcome, RunResult, Service, Status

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
    run.add_argument("--duration", type=_positive_float, metavar="S", help="stop after S seconds")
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
    monitor.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="daemon or router endpoint"
    )
    monitor.add_argument("--user", help="Zenoh user name")
    monitor.add_argument("--password", help="Zenoh password")
    monitor.add_argument("--tls-root-ca", metavar="PEM", help="CA certificate for tls/ endpoints")
    monitor.add_argument("--period", type=_positive_float, default=1.0, help="refresh period, s")
    monitor.add_argument("--duration", type=_positive_float, help="stop after S seconds")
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
    router.add_argument("--duration", type=_positive_float, help="stop after S seconds")
    router.set_defaults(func=_cmd_router)

    sim = sub.add_parser("sim", help="run the service on the virtual clock until the outcome")
    sim.add_argument("config", nargs="?", type=Path, help="service config (default: embedded)")
    sim.add_argument("--arena", metavar="FILE[#INDEX]", help="arena file (and index in it)")
    sim.add_argument("--log", type=Path, metavar="PATH", help="record an MCAP log")
    sim.add_argument("--seed", type=int, help="random seed of the simulation")
    sim.add_argument("--timeout", type=_positive_float, metavar="S", help="simulated time limit")
    sim.add_argument("--json", action="store_true", help="print the summary as JSON")
    sim.set_defaults(func=_cmd_sim)

    check = sub.add_parser("check", help="validate a config and exit")
    check.add_argument("config", type=Path)
    check.set_defaults(func=_cmd_check)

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


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


# -- run ------------------------------------------------------------------------------------------
def _cmd_run(args: argparse.Namespace) -> int:
    loaded = load_any_config(args.config)
    notifier = SystemdNotifier()
    service: Service | ArmService
    if isinstance(loaded, ArmConfig):
        if args.listen or args.connect:
            raise ConfigError(f"{loaded.source}: zenoh: not available for the arm yet")
        service = ArmService(
            loaded, MonotonicClock(), log_path=args.log, on_event=_print_event, notifier=notifier
        )
        return _run_until_signal(service, args)
    config = loaded
    if args.listen or args.connect:
        zenoh_settings = _replace_checked(
            config.source,
            "zenoh",
            config.zenoh,
            listen=tuple(args.listen or config.zenoh.listen),
            connect=tuple(args.connect or config.zenoh.connect),
        )
        config = dataclasses.replace(config, zenoh=zenoh_settings)
    service = Service(
        config,
        MonotonicClock(),
        log_path=args.log,
        on_status=_print_status,
        on_event=_print_event,
        zenoh=not args.no_zenoh,
        notifier=notifier,
    )
    return _run_until_signal(service, args)


def _run_until_signal(service: Service | ArmService, args: argparse.Namespace) -> int:
    def stop(signum: int, frame: FrameType | None) -> None:
        del frame
        print(f"nfdrive: {signal.Signals(signum).name}: stopping", file=sys.stderr)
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
    from nfdrive.client import DEFAULT_CONNECT, Fleet, format_fleet, open_session

    session = open_session(
        args.connect or DEFAULT_CONNECT,
        user=args.user,
        password=args.password,
        tls_root_ca=args.tls_root_ca,
    )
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


def _print_status(status: Status) -> None:
    fault = f" fault: {status.fault}" if status.fault else ""
    print(
        f"t={status.time_s:7.1f}s pose=({status.x_m:8.2f}, {status.y_m:8.2f}, "
        f"{math.degrees(status.yaw_rad):6.1f} deg) goal {status.distance_to_goal_m:7.2f} m "
        f"v={status.linear_mps:5.2f} m/s w={status.angular_radps:+5.2f} rad/s "
        f"peak={status.peak_activation:+5.2f} {status.mode.value:<9} | {status.state.value}, "
        f"overruns {status.overruns}, p99 {status.period_p99_ms:.1f} ms, "
        f"dropped {status.dropped}{fault}",
        flush=True,
    )


def _print_event(event: EventRecord) -> None:
    if event.kind.startswith("outcome_") or event.kind in ("fault", "collapsed"):
        print(f"nfdrive: {event.kind}: {event.detail}", flush=True)


def _summary_line(result: RunResult) -> str:
    reach = "-" if result.reach_time_s is None else f"{result.reach_time_s:.2f} s"
    return (
        f"{result.outcome.value}: reached in {reach}, path {result.path_length_m:.2f} m, "
        f"min clearance {result.min_clearance_m:.2f} m, {result.ticks} ticks, "
        f"overruns {result.overruns}, {result.ticks_per_s:.0f} ticks/s"
        + (f", fault: {result.fault}" if result.fault else "")
    )


# -- sim ------------------------------------------------------------------------------------------
def _cmd_sim(args: argparse.Namespace) -> int:
    loaded = load_any_config(args.config)
    if isinstance(loaded, ArmConfig):
        for flag, value in (("--arena", args.arena), ("--seed", args.seed)):
            if value is not None:
                raise ConfigError(f"{loaded.source}: {flag}: the arm scene has no such option")
        if args.timeout is not None:
            loaded = dataclasses.replace(
                loaded, service=dataclasses.replace(loaded.service, timeout_s=args.timeout)
            )
        result = ArmService(loaded, VirtualClock(), log_path=args.log).run()
    else:
        result = Service(_sim_config(args, loaded), VirtualClock(), log_path=args.log).run()
    if args.json:
        print(json.dumps(result.to_dict(), sort_keys=True))
    else:
        print(_summary_line(result))
    return EXIT_OK if result.outcome is Outcome.REACHED else EXIT_NOT_REACHED


def _sim_config(args: argparse.Namespace, config: Config) -> Config:
    from nfdrive.sim.arena import split_arena_ref

    if config.driver != "sim":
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
    config = load_any_config(args.config)
    load_driver(config.driver).check_config(config.driver_options)
    if isinstance(config, Config) and config.ranges is not None:
        load_range_source(config.ranges).check_config(config.ranges_options)
    print(
        f"{config.source}: ok (driver {config.driver}, {config.controller.neurons} neurons, "
        f"{config.service.rate_hz:g} Hz)"
    )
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
    print(report)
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
