"""The operator's shell commands: ``nfdrive goal | stop | resume | estop | reset | status |
params``, each one query to a daemon through :class:`nfdrive.client.Robot` (the same Zenoh API
as scripts use) and one line of answer.

Where to reach the daemon: ``--connect ENDPOINT`` (repeat; default ``tcp/127.0.0.1:7447``),
``--robot ID`` (default ``$NFDRIVE_ROBOT``, else ``r1``). Credentials for a daemon or router with
access control never need the command line (where ``ps`` shows them to every user): the user
from ``--user`` or ``$NFDRIVE_USER`` and the password from ``$NFDRIVE_PASSWORD``, or both from
``--credentials FILE``, one ``user:password`` line (the format of the router's credentials
file; keep it mode 0600).

Exit codes: 0 the daemon did it; 1 the daemon refused (its reason on stderr); 2 bad input
(arguments, credentials file, endpoint); 3 no daemon answered at the endpoints.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import orjson
import zenoh

from nfdrive.client import (
    DEFAULT_CONNECT,
    CommandRefusedError,
    DaemonUnreachableError,
    Robot,
    open_session,
)
from nfdrive.errors import ConfigError

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_BAD_INPUT = 2
EXIT_NO_DAEMON = 3

EXIT_CODES = (
    "exit codes: 0 done, 1 refused by the daemon (its reason on stderr), 2 bad input, "
    "3 no daemon answered"
)

USER_ENV = "NFDRIVE_USER"
PASSWORD_ENV = "NFDRIVE_PASSWORD"
ROBOT_ENV = "NFDRIVE_ROBOT"
#: How long a command waits for the daemon (its token, then its answer) by default.
DEFAULT_TIMEOUT_S = 5.0
#: A reset restarts a faulted driver before it answers: it may take this long.
RESET_TIMEOUT_S = 30.0


def add_connection_options(parser: argparse.ArgumentParser, *, robot: bool = True) -> None:
    """``--connect``, the credentials, ``--tls-root-ca`` (and ``--robot``, ``--timeout``)."""
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"daemon or router endpoint (repeat; default {DEFAULT_CONNECT[0]})",
    )
    parser.add_argument("--user", help=f"Zenoh user name (default ${USER_ENV})")
    parser.add_argument(
        "--credentials",
        type=Path,
        metavar="FILE",
        help=f"a file of one user:password line (else the password from ${PASSWORD_ENV})",
    )
    parser.add_argument("--tls-root-ca", metavar="PEM", help="CA certificate for tls/ endpoints")
    if robot:
        parser.add_argument(
            "--robot",
            default=os.environ.get(ROBOT_ENV, "r1"),
            metavar="ID",
            help=f"robot id (default ${ROBOT_ENV}, else r1)",
        )
        parser.add_argument(
            "--timeout",
            type=positive_float,
            default=DEFAULT_TIMEOUT_S,
            metavar="S",
            help=f"wait this long for the daemon (default {DEFAULT_TIMEOUT_S:g} s)",
        )
        parser.add_argument("--json", action="store_true", help="print the daemon's reply")


def credentials(
    args: argparse.Namespace, *, password: str | None = None
) -> tuple[str | None, str | None]:
    """The user and password to connect with: ``--credentials FILE``, else ``--user`` or
    ``$NFDRIVE_USER`` with ``$NFDRIVE_PASSWORD`` (or ``password``, from a legacy option)."""
    if args.credentials is not None:
        return _read_credentials(args.credentials, args.user)
    user = args.user or os.environ.get(USER_ENV) or None
    secret = password if password is not None else os.environ.get(PASSWORD_ENV)
    if user is None and secret is not None:
        given = "--password" if password is not None else f"${PASSWORD_ENV}"
        raise ConfigError(f"{given} is set: give the user too (--user or ${USER_ENV})")
    if user is not None and secret is None:
        raise ConfigError(
            f"user {user!r}: no password: set ${PASSWORD_ENV} or give --credentials FILE"
        )
    return user, secret


def _read_credentials(path: Path, user: str | None) -> tuple[str, str]:
    try:
        text = path.read_text(encoding="utf-8")
        mode = path.stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the credentials: {exc}") from None
    if mode & 0o077:  # as ssh does with a private key: say so, and go on
        print(f"nfdrive: warning: {path}: others may read it (chmod 600 {path})", file=sys.stderr)
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if len(lines) != 1 or ":" not in lines[0]:
        raise ConfigError(f"{path}: expected one line user:password")
    name, _, secret = lines[0].strip().partition(":")
    if not name or not secret:
        raise ConfigError(f"{path}: expected one line user:password (both non-empty)")
    if user is not None and user != name:
        raise ConfigError(f"{path}: holds the user {name!r}, not --user {user!r}")
    return name, secret


def open_client_session(args: argparse.Namespace, *, password: str | None = None) -> zenoh.Session:
    """A client session from the parsed connection options (bad input: ConfigError)."""
    user, secret = credentials(args, password=password)
    endpoints = args.connect or list(DEFAULT_CONNECT)
    try:
        return open_session(endpoints, user=user, password=secret, tls_root_ca=args.tls_root_ca)
    except zenoh.ZError as exc:
        raise ConfigError(f"--connect {' '.join(endpoints)}: {exc}") from None


def register(sub: Any) -> None:
    """Add the operator's commands to the ``nfdrive`` subparsers."""
    goal = sub.add_parser(
        "goal", help="send the robot a goal (a base's in the world frame, an arm's with --z)"
    )
    goal.add_argument("x_m", type=finite_float, metavar="X", help="metres")
    goal.add_argument("y_m", type=finite_float, metavar="Y", help="metres")
    goal.add_argument(
        "--z",
        dest="z_m",
        type=finite_float,
        metavar="Z",
        help="an arm's goal height, metres, base frame (required for an arm, refused for a base)",
    )
    goal.add_argument(
        "--tolerance", type=positive_float, metavar="M", help="reached within M metres"
    )
    for name, text in (
        ("stop", "ramp to zero and hold until resume"),
        ("resume", "move again after a stop or a reset"),
        ("estop", "emergency stop: zero at once, latched until reset"),
        ("reset", "clear the e-stop latch and a fault (restarting the driver); stays stopped"),
        ("status", "the daemon's state: lifecycle, mode, pose, goal, command, fault"),
    ):
        sub.add_parser(name, help=text)
    params = sub.add_parser("params", help="the tunable parameters: list, get one, set one")
    params.add_argument(
        "action", nargs="?", choices=("get", "set"), default="get", help="default: get"
    )
    params.add_argument("key", nargs="?", help="a parameter name")
    params.add_argument("value", nargs="?", type=finite_float, help="set: the new value")
    for name in ("goal", "stop", "resume", "estop", "reset", "status", "params"):
        parser = sub.choices[name]
        parser.epilog = EXIT_CODES
        add_connection_options(parser)
        parser.set_defaults(func=run_command, operator_command=name)


def run_command(args: argparse.Namespace) -> int:
    """Run one operator command; the exit code as documented above."""
    if args.operator_command == "params":
        _check_params_args(args)
    session = open_client_session(args)
    robot = Robot(args.robot, session=session, timeout_s=args.timeout)
    robot.endpoints = tuple(args.connect or DEFAULT_CONNECT)
    try:
        robot.wait_alive()
        reply = _ACTIONS[args.operator_command](robot, args)
    except CommandRefusedError as exc:
        print(f"nfdrive: refused: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except DaemonUnreachableError as exc:
        print(f"nfdrive: error: {exc}", file=sys.stderr)
        return EXIT_NO_DAEMON
    finally:
        robot.close()
        session.close()  # type: ignore[no-untyped-call]
    if args.json:
        print(orjson.dumps(reply, option=orjson.OPT_SORT_KEYS).decode())
        return EXIT_OK
    print(_describe(args, reply))
    return EXIT_OK


def _check_params_args(args: argparse.Namespace) -> None:
    if args.action == "set" and (args.key is None or args.value is None):
        raise ConfigError("params set: expected KEY VALUE")
    if args.action == "get" and args.value is not None:
        raise ConfigError("params get: expected at most a KEY")


def _goal(robot: Robot, args: argparse.Namespace) -> dict[str, Any]:
    """The goal, once the daemon's kind says which coordinates it takes: an arm's goal is a
    point in space and a missing ``--z`` is refused (no height is guessed: the flange's own
    would be as much a surprise as zero); a base's is on the ground and ``--z`` is refused."""
    kind = robot.status().get("kind")
    if kind == "arm" and args.z_m is None:
        raise CommandRefusedError(
            f"{args.robot} is an arm: its goal is a point in space: give --z Z (metres, base frame)"
        )
    if kind != "arm" and args.z_m is not None:
        raise CommandRefusedError(
            f"{args.robot} is a mobile base ({kind}): its goal is X Y on the ground, world "
            "frame: --z is for an arm"
        )
    return robot.set_goal(args.x_m, args.y_m, args.tolerance, z_m=args.z_m)


def _params(robot: Robot, args: argparse.Namespace) -> dict[str, Any]:
    if args.action == "set":
        return robot.set_params(**{args.key: args.value})
    reply = robot.params()
    if args.key is not None and args.key not in reply["params"]:
        names = ", ".join(reply["params"])
        raise CommandRefusedError(f"{args.key}: not a tunable parameter (one of {names})")
    return reply


_ACTIONS: dict[str, Callable[[Robot, argparse.Namespace], dict[str, Any]]] = {
    "goal": _goal,
    "stop": lambda robot, _: robot.stop(),
    "resume": lambda robot, _: robot.resume(),
    "estop": lambda robot, _: robot.estop(),
    "reset": lambda robot, _: robot.reset(timeout_s=RESET_TIMEOUT_S),
    "status": lambda robot, _: {"status": robot.status()},
    "params": _params,
}

_DONE = {
    "stop": "stopping: ramping to zero, holding (nfdrive resume moves again)",
    "resume": "moving again",
    "estop": "e-stop latched: zero command (nfdrive reset, then nfdrive resume)",
    "reset": "latches and fault cleared; stopped until nfdrive resume",
}


def _describe(args: argparse.Namespace, reply: dict[str, Any]) -> str:
    """The answer as one line (``status``, ``params``: a few)."""
    robot, name = args.robot, args.operator_command
    if name == "goal":
        g = reply["goal"]
        z = f", {g['z_m']:g}" if "z_m" in g else ""
        return (
            f"{robot}: goal ({g['x_m']:g}, {g['y_m']:g}{z}) m within {g['tolerance_m']:g} m: "
            "accepted"
        )
    if name in _DONE:
        return f"{robot}: {_DONE[name]}"
    if name == "status":
        return format_status(robot, reply["status"])
    if args.action == "set":
        changed = ", ".join(f"{key} = {value:g}" for key, value in reply["set"].items())
        return f"{robot}: {changed} (applied between ticks)"
    values, bounds = reply["params"], reply["bounds"]
    if args.key is not None:
        return f"{values[args.key]:g}"
    lines = [f"{'parameter':<20} {'value':>10}  bounds"]
    for key, value in values.items():
        b = bounds[key]
        low = "[" if b["low_included"] else "("
        lines.append(f"{key:<20} {value:>10g}  {low}{b['low']:g}, {b['high']:g}]")
    return "\n".join(lines)


def format_status(robot: str, status: dict[str, Any]) -> str:
    """The daemon's ``status`` as a few lines a person reads."""
    flags = [
        name
        for name, on in (
            ("e-stop latched", status.get("estop_latched")),
            ("paused", status.get("paused")),
        )
        if on
    ]
    head = f"{robot}: {status.get('lifecycle', '-')}, {status.get('mode', '-')}"
    lines = [head + (f" ({', '.join(flags)})" if flags else "")]
    pose = status.get("pose")
    if pose:
        lines.append(
            f"  pose     ({pose['x_m']:.2f}, {pose['y_m']:.2f}) m, "
            f"heading {math.degrees(pose['yaw_rad']):.1f} deg"
        )
    flange = status.get("flange")
    if flange:
        lines.append(
            f"  flange   ({flange['x_m']:.3f}, {flange['y_m']:.3f}, {flange['z_m']:.3f}) m"
        )
    goal = status.get("goal")
    if goal:
        away = status.get("distance_to_goal_m")
        z = f", {goal['z_m']:g}" if "z_m" in goal else ""
        lines.append(
            f"  goal     ({goal['x_m']:g}, {goal['y_m']:g}{z}) m within {goal['tolerance_m']:g} m"
            + ("" if away is None else f", {away:.2f} m away")
        )
    elif status.get("mode") == "idle":
        lines.append("  goal     none: idle, holding until nfdrive goal")
    command = status.get("command")
    if command:
        lines.append(
            f"  command  {command['linear_mps']:.2f} m/s, {command['angular_radps']:+.2f} rad/s"
        )
    if status.get("peak_activation") is not None:
        lines.append(f"  peak     {status['peak_activation']:.2f}")
    if status.get("fault"):
        lines.append(f"  fault    {status['fault']}")
    return "\n".join(lines)


def finite_float(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number above zero."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value
