"""Start daemons and routers as separate processes on free loopback ports, and end them; probe
them as an outside tester would, with a raw Zenoh session."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
import pytest
import zenoh

from nfdrive.client import DaemonUnreachableError, Robot, open_session
from nfdrive.runtime.service import RunResult, Service

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO / "configs" / "default.toml"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` every 0.1 s until it holds, or fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def write_config(tmp_path: Path, name: str, extra: str = "", robot_id: str = "r1") -> Path:
    """The default config with another robot id, the arena path made absolute, and ``extra``
    tables (e.g. ``[zenoh]``) replacing the default's."""
    text = DEFAULT_CONFIG.read_text()
    text = text.replace('robot_id = "r1"', f'robot_id = "{robot_id}"')
    text = text.replace(
        '"arenas/paper_fig2.toml"', f'"{REPO / "configs" / "arenas" / "paper_fig2.toml"}"'
    )
    if extra:
        # Drop the default [zenoh] table and what follows it (only comments), then add ours.
        text = text[: text.index("[zenoh]")] + extra
    path = tmp_path / name
    path.write_text(text)
    return path


class Process:
    """A child process we started; ended by its PID only."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self._out = log.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "nfdrive", *args],
            stdout=self._out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout=timeout_s)

    def end(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        self._out.close()

    def output(self) -> str:
        self._out.flush()
        return self.log.read_text()


@contextmanager
def daemon(tmp_path: Path, config: Path, *args: str, name: str = "daemon") -> Iterator[Process]:
    """``nfdrive run CONFIG ARGS`` in its own process, ended (SIGKILL by PID) on exit."""
    process = Process(["run", str(config), *args], tmp_path / f"{name}.out")
    try:
        yield process
    finally:
        process.end()


@contextmanager
def service_thread(
    service: Service, endpoint: str, duration_s: float = 60.0
) -> Iterator[tuple[Robot, list[RunResult]]]:
    """``service.run(duration_s)`` on a thread of this process (its Zenoh link listening on
    ``endpoint``; in-process emulated devices need it there), and a client of it, waited on
    until ready (:func:`wait_ready`); on exit the client closed, the run stopped and joined.
    The list holds the run's result once it ended. The duration is a no-hang bound: a test
    whose waits add up to more gives its own (the run ending first reads "no state")."""
    results: list[RunResult] = []
    runner = threading.Thread(target=lambda: results.append(service.run(duration_s=duration_s)))
    runner.start()
    robot = Robot(service.config.service.robot_id, connect=[endpoint])
    try:
        wait_ready(robot)
        yield robot, results
    finally:
        robot.close()
        service.request_stop()
        runner.join(timeout=30.0)
    assert not runner.is_alive()


def wait_ready(robot: Robot, timeout_s: float = 20.0) -> dict[str, object]:
    """Ask for status until the daemon answers with its loop running (or faulted, or stopped).

    The daemon answers ``unconfigured`` and then ``inactive`` while its driver starts: a test
    that asserts on the lifecycle or sends a goal waits past those, not only for an answer.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            status = robot.status()
        except DaemonUnreachableError:
            if time.monotonic() > deadline:
                raise
        else:
            if status.get("lifecycle") not in ("unconfigured", "inactive"):
                return status
            if time.monotonic() > deadline:
                raise AssertionError(f"the daemon is still starting after {timeout_s} s: {status}")
        time.sleep(0.2)


#: usrpwd users of the access-control tests: operator, viewer, and a daemon per robot id.
PASSWORDS = {
    "operator": "op-secret",
    "viewer": "view-secret",
    **{rid: f"{rid}-secret" for rid in ("r1", "r2", "r3")},
}

ACL = """
[zenoh]
listen = ["{endpoint}"]
user = "r1"
password = "r1-secret"
credentials_file = "{credentials}"
operators = ["operator"]
viewers = ["viewer"]
"""


ROUTER_ACL = """
[zenoh]
listen = ["{endpoint}"]
credentials_file = "{credentials}"
operators = ["operator"]
viewers = ["viewer"]
daemons = ["r1", "r2", "r3"]
"""

CLIENT = """
[zenoh]
mode = "client"
listen = []
connect = ["{router}"]
"""


def write_credentials(tmp_path: Path) -> Path:
    """The ``user:password`` file of :data:`PASSWORDS`."""
    path = tmp_path / "credentials.txt"
    path.write_text("".join(f"{user}:{password}\n" for user, password in PASSWORDS.items()))
    return path


def acl_config(tmp_path: Path, endpoint: str, name: str = "acl.toml") -> Path:
    """A config of robot r1 listening on ``endpoint`` with usrpwd and the ACL on."""
    table = ACL.format(endpoint=endpoint, credentials=write_credentials(tmp_path))
    return write_config(tmp_path, name, table)


def client_config(tmp_path: Path, robot_id: str, router: str, *, acl: bool) -> Path:
    """A config of a daemon in client mode to ``router``, as user ``robot_id`` if ``acl``."""
    table = CLIENT.format(router=router)
    if acl:
        table += f'user = "{robot_id}"\npassword = "{PASSWORDS[robot_id]}"\n'
    return write_config(tmp_path, f"{robot_id}.toml", table, robot_id=robot_id)


@contextmanager
def router(
    tmp_path: Path, endpoint: str, *, acl: bool, name: str = "router", extra: str = ""
) -> Iterator[Process]:
    """``nfdrive router`` on ``endpoint``, with the fleet's ACL (:data:`ROUTER_ACL`) if ``acl``
    and ``extra`` keys in its ``[zenoh]`` table; ended by PID on exit."""
    args = ["router", "--listen", endpoint]
    if acl or extra:
        table = f'[zenoh]\nlisten = ["{endpoint}"]\n'
        if acl:
            table = ROUTER_ACL.format(endpoint=endpoint, credentials=write_credentials(tmp_path))
        config = tmp_path / f"{name}.toml"
        config.write_text(table + extra)
        args.insert(1, str(config))
    process = Process(args, tmp_path / f"{name}.out")
    try:
        yield process
    finally:
        process.end()


def raw_session(endpoint: str, user: str | None = None, *, mode: str = "peer") -> zenoh.Session:
    """A bare Zenoh session to ``endpoint`` (as ``user`` of :data:`PASSWORDS`, if given), a
    peer like our tools or a client. A router forwards between a client and a peer, not
    between two peers (they are meant to connect directly)."""
    password = None if user is None else PASSWORDS[user]
    if mode == "peer":
        return open_session([endpoint], user=user, password=password)
    config = zenoh.Config()
    config.insert_json5("mode", orjson.dumps(mode).decode())
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", orjson.dumps([endpoint]).decode())
    if user is not None:
        credentials = {"user": user, "password": password}
        config.insert_json5("transport/auth/usrpwd", orjson.dumps(credentials).decode())
    return zenoh.open(config)


@dataclass(frozen=True)
class Answer:
    """One reply to a raw query."""

    ok: bool
    #: The reply decoded, or None if it was not a JSON object.
    body: dict[str, Any] | None
    size_bytes: int
    #: The session id of the replier, as Zenoh reports it.
    replier: str | None

    @property
    def error(self) -> str:
        return "" if self.body is None else str(self.body.get("error", ""))


def raw_get(
    session: zenoh.Session, key: str, payload: bytes | None = None, timeout_s: float = 2.0
) -> list[Answer]:
    """Every reply to one query within ``timeout_s``, from every queryable it reaches (not
    Zenoh's own ``Timeout`` error, which says that a queryable reached never answered)."""
    answers = []
    replies = session.get(
        key,
        payload=payload,
        timeout=timeout_s,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    for reply in replies:
        sample = reply.ok if reply.ok is not None else reply.err
        data = b"" if sample is None else sample.payload.to_bytes()
        if reply.ok is None and data == b"Timeout":
            continue
        try:
            body = orjson.loads(data)
        except orjson.JSONDecodeError:
            body = None
        replier = reply.replier_id
        answers.append(
            Answer(
                reply.ok is not None,
                body if isinstance(body, dict) else None,
                len(data),
                None if replier is None else str(replier.zid),
            )
        )
    return answers


def rss_kib(pid: int) -> dict[str, int]:
    """A process's resident set now (``VmRSS``) and at its peak (``VmHWM``), in KiB."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            fields[name] = int(value.split()[0])
    return fields


def make_certificates(folder: Path) -> tuple[Path, Path, Path]:
    """A throwaway CA and a server certificate for 127.0.0.1, made with the openssl CLI."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=nfdrive-test-ca",
    )
    run(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        "-subj",
        "/CN=localhost",
    )
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run(
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    )
    return folder / "ca.pem", folder / "server.pem", folder / "server.key"
