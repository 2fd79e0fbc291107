"""The daemon's Zenoh side: one session, telemetry publishers, command queryables, liveliness.

Every key lives under ``nfdrive/<robot_id>/`` (the key space and the roles are in
:mod:`nfdrive.io.zenoh_access`):

============================  ============  ====================================================
key                           kind          payload (JSON, the robot kind's messages)
============================  ============  ====================================================
``state``                     publisher     ``nfdrive.State`` (an arm: ``nfdrive.ArmState`` with
                                            its joints and flange)
``field``                     publisher     ``nfdrive.Field`` (an arm: ``nfdrive.ArmField``)
``scan``                      publisher     ``foxglove.LaserScan`` (a mobile base only)
``diagnostics``               publisher     ``nfdrive.Diagnostics``
``event``                     publisher     ``nfdrive.Event``
``alive/<zid>``               liveliness    (token; vanishes when the daemon does; ``<zid>`` is
                                            the session id its replies and samples carry)
``cmd/goal`` ``cmd/stop``     queryable     request JSON in the query payload, reply ``{"ok":
``cmd/resume`` ``cmd/estop``                true, ...}`` or an error reply ``{"ok": false,
``cmd/reset`` ``status``                    "error": "..."}``
``params``
============================  ============  ====================================================

The control loop never waits on Zenoh: it hands the newest tick to :meth:`ZenohLink.offer`
(a lock and an assignment); a publisher thread builds the kind's messages of it (``messages``,
by key), encodes and puts them at the configured rates with congestion control DROP. A tick the
thread had no time to publish is counted as dropped.

Queries are answered on Zenoh's own threads, before anything is parsed: a query whose key
expression is not exactly the queryable's key (a wildcard reaches every queryable it
intersects, in no fixed order) gets an error naming the key to use, and runs nothing; a payload
where none is expected is never read; a payload over ``max_payload_bytes`` is refused unread.
Zenoh itself drops any message over ``max_message_bytes`` while reassembling it (shared memory
is off, so no message goes around that), so one huge query cannot hold more memory than that.
Then the handler the service passes in answers, at once or later (a command the loop must
apply first): a later answer goes out on a reply thread.
"""

from __future__ import annotations

import enum
import json
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
import zenoh

from nfdrive.closing import Closing
from nfdrive.errors import ConfigError
from nfdrive.interfaces import require
from nfdrive.io.messages import EventRecord, Message, encode, event_message
from nfdrive.io.zenoh_access import QUERIES, TELEMETRY, alive_key, daemon_acl, robot_prefix

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/[^\s/]+:\d{1,5}$")
_USER = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

#: Answers one query, exactly once: ``(ok, reply message)``. Safe to call from any thread.
Responder = Callable[[bool, Message], None]
#: A query handler: ``(name, payload or None, respond)``; it calls ``respond`` at once or later.
QueryHandler = Callable[[str, bytes | None, Responder], None]
#: Longest error text sent back; whatever a client sent is never echoed in full.
MAX_ERROR_CHARS = 240


class ZenohMode(enum.Enum):
    """The Zenoh node mode of the daemon's session."""

    PEER = "peer"
    CLIENT = "client"
    ROUTER = "router"


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """``[zenoh]`` of the service config.

    Defaults: peer mode listening on loopback only, multicast scouting always off.
    For a fleet: ``mode = "client"`` and ``connect`` to a router.
    Access control: ``user``/``password`` identify this daemon to what it connects to;
    ``credentials_file`` (lines of ``user:password``) lists who may connect to it; when
    ``operators`` or ``viewers`` are set an ACL denies everything by default and gives each role
    its rights (:mod:`nfdrive.io.zenoh_access`). A client daemon has no roles of its own: its
    router enforces them (usrpwd authenticates only the connecting side, so the daemon could
    not even tell its router by name: ``recv_open_syn`` in Zenoh's ``auth/usrpwd.rs``).
    ``daemons`` is for ``nfdrive router`` only: the users that are daemons, each the robot of
    the same id.

    Input bounds: a query payload over ``max_payload_bytes`` is refused unread; Zenoh drops a
    message over ``max_message_bytes`` (16 times that) while reassembling it.
    """

    enabled: bool = True
    mode: ZenohMode = ZenohMode.PEER
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    state_hz: float = 20.0
    field_hz: float = 5.0
    scan_hz: float = 5.0
    diagnostics_hz: float = 1.0
    user: str | None = None
    password: str | None = None
    credentials_file: Path | None = None
    operators: tuple[str, ...] = ()
    viewers: tuple[str, ...] = ()
    tls_root_ca: Path | None = None
    tls_certificate: Path | None = None
    tls_private_key: Path | None = None
    #: Longest query payload read (``cmd/goal``, ``params``); larger ones are refused unread.
    max_payload_bytes: int = 65536
    daemons: tuple[str, ...] = ()
    #: Longest wait for the session to close at shutdown (a hung peer can stall it).
    close_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            for endpoint in getattr(self, name):
                require(
                    bool(_ENDPOINT.match(endpoint)),
                    name,
                    "endpoints like 'tcp/127.0.0.1:7447'",
                    endpoint,
                )
        for name in ("state_hz", "field_hz", "scan_hz", "diagnostics_hz"):
            value = getattr(self, name)
            require(0.0 < value <= 1000.0, name, "a rate in (0, 1000] Hz", value)
        require(
            (self.user is None) == (self.password is None),
            "password",
            "user and password given together",
            self.password,
        )
        require(
            not (self.operators or self.viewers) or self.credentials_file is not None,
            "credentials_file",
            "a credentials file when operators or viewers are set",
            self.credentials_file,
        )
        require(
            not (self.operators or self.viewers) or self.mode is not ZenohMode.CLIENT,
            "operators",
            "no roles on a client daemon (its router enforces them)",
            self.operators or self.viewers,
        )
        for name in ("operators", "viewers", "daemons"):
            for user in getattr(self, name):
                require(bool(_USER.match(user)), name, "names of letters, digits, _ or -", user)
        require(
            1024 <= self.max_payload_bytes <= 16 * 1024 * 1024,
            "max_payload_bytes",
            "a size in [1024, 16777216] bytes",
            self.max_payload_bytes,
        )
        require(
            self.close_timeout_s > 0.0, "close_timeout_s", "a positive time", self.close_timeout_s
        )

    @property
    def max_message_bytes(self) -> int:
        """Zenoh's reassembly limit (``transport/link/rx/max_message_size``): a query between
        ``max_payload_bytes`` and this still gets an error reply; a larger one is dropped."""
        return 16 * self.max_payload_bytes


def session_config(settings: ZenohSettings, acl: Message | None = None) -> zenoh.Config:
    """The Zenoh config of a session: mode, endpoints, no multicast scouting, message size
    limit, auth, TLS, and the ACL if given."""
    config = zenoh.Config()

    def put(key: str, value: object) -> None:
        config.insert_json5(key, json.dumps(value))

    put("mode", settings.mode.value)
    put("scouting/multicast/enabled", False)
    put("listen/endpoints", list(settings.listen))
    put("connect/endpoints", list(settings.connect))
    put("transport/link/rx/max_message_size", settings.max_message_bytes)
    # Shared memory is on by default and moves every local message over 3 KB into a 16 MiB
    # pool instead of fragments, around the size limit above (DEFAULT_CONFIG.json5,
    # transport/shared_memory/transport_optimization): off, so that the limit holds.
    put("transport/shared_memory/enabled", False)
    if settings.user is not None:
        usrpwd: dict[str, str] = {"user": settings.user, "password": settings.password or ""}
        if settings.credentials_file is not None:
            usrpwd["dictionary_file"] = str(settings.credentials_file)
        put("transport/auth/usrpwd", usrpwd)
    elif settings.credentials_file is not None:
        put("transport/auth/usrpwd", {"dictionary_file": str(settings.credentials_file)})
    if settings.tls_root_ca is not None:
        put("transport/link/tls/root_ca_certificate", str(settings.tls_root_ca))
    if settings.tls_certificate is not None and settings.tls_private_key is not None:
        put("transport/link/tls/listen_certificate", str(settings.tls_certificate))
        put("transport/link/tls/listen_private_key", str(settings.tls_private_key))
    if acl is not None:
        put("access_control", acl)
    return config


@dataclass(slots=True)
class _Rate:
    period_ns: int
    next_ns: int = 0

    def due(self, now_ns: int) -> bool:
        if now_ns < self.next_ns:
            return False
        self.next_ns = max(self.next_ns + self.period_ns, now_ns)
        return True


class ZenohLink(Closing):
    """The daemon's Zenoh session; a context manager, ``close()`` idempotent and time-bounded."""

    def __init__(
        self,
        settings: ZenohSettings,
        robot_id: str,
        handler: QueryHandler,
        messages: Mapping[str, Callable[[Any], Message]],
    ) -> None:
        self.settings = settings
        self.robot_id = robot_id
        self.prefix = robot_prefix(robot_id)
        self._handler = handler
        acl = None
        if settings.operators or settings.viewers:
            acl = daemon_acl(robot_id, settings.operators, settings.viewers)
        self._config = session_config(settings, acl)
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._sent: dict[str, int] = {}
        self._queryables: list[zenoh.Queryable[None]] = []
        self._token: zenoh.LivelinessToken | None = None
        #: The session's id once open, the last part of the ``alive`` token's key.
        self.zid: str | None = None
        self._lock = threading.Condition()
        self._latest: Any = None
        self._messages = dict(messages)
        self._latest_taken = True
        self._diagnostics: Message | None = None
        self._events: list[EventRecord] = []
        self._replies: queue.SimpleQueue[tuple[zenoh.Query, bool, Message] | None] = (
            queue.SimpleQueue()
        )
        self.dropped = 0
        self.published = 0
        self._closed = False
        hz = {"state": settings.state_hz, "field": settings.field_hz, "scan": settings.scan_hz}
        self._rates = {name: _Rate(round(1e9 / hz[name])) for name in self._messages}
        self._diag_rate = _Rate(round(1e9 / settings.diagnostics_hz))
        try:
            self._open()
        except zenoh.ZError as exc:
            if settings.mode is not ZenohMode.CLIENT:
                raise ConfigError(
                    f"zenoh: cannot open a session (listen {list(settings.listen)}): {exc}"
                ) from None
            # A client needs its router at open; the robot must not wait for it: keep trying
            # from the publisher thread and drop telemetry until then.
            self.open_error: str | None = str(exc)
        else:
            self.open_error = None
        self._thread = threading.Thread(target=self._run, name="nfdrive-zenoh", daemon=True)
        self._thread.start()
        # Answers given after the callback returned (a command the loop applied) go out here:
        # a reply can wait on a slow querier's link, and neither the loop nor telemetry may.
        self._replier = threading.Thread(
            target=self._reply_later, name="nfdrive-zenoh-reply", daemon=True
        )
        self._replier.start()

    #: Seconds between attempts to reach the router in client mode.
    REOPEN_PERIOD_S = 1.0

    def _open(self) -> None:
        session = zenoh.open(self._config)
        drop = zenoh.CongestionControl.DROP
        self._publishers = {
            name: session.declare_publisher(f"{self.prefix}/{name}", congestion_control=drop)
            for name in TELEMETRY
        }
        self._sent = dict.fromkeys(TELEMETRY, 0)
        # Direct callbacks (not zenoh-python's default of a Python thread fed by a 256-query
        # channel per queryable): each query is handled on the Zenoh thread that received it,
        # so an e-stop waits in no channel behind a flood of goals, and no query is held
        # in memory beyond the one being answered.
        self._queryables = [
            session.declare_queryable(
                f"{self.prefix}/{name}",
                zenoh.handlers.Callback(self._on_query(name), indirect=False),
            )
            for name in QUERIES
        ]
        self.zid = str(session.zid())
        self._token = session.liveliness().declare_token(alive_key(self.robot_id, self.zid))
        self._session = session

    @property
    def connected(self) -> bool:
        """Whether the session is open (a client may still be looking for its router)."""
        return self._session is not None

    # -- the loop's side (never blocks on the network) ---------------------------------------
    def offer(self, tick: Any) -> None:
        """Hand over the newest tick; the publisher thread sends what its rates call for."""
        with self._lock:
            if not self._latest_taken:
                self.dropped += 1
            self._latest = tick
            self._latest_taken = False
            self._lock.notify()

    def offer_diagnostics(self, message: Message) -> None:
        """Hand over the newest diagnostics (published at ``diagnostics_hz``)."""
        with self._lock:
            self._diagnostics = message

    def offer_event(self, event: EventRecord) -> None:
        """Queue an event; events are always published, in order."""
        with self._lock:
            self._events.append(event)
            self._lock.notify()

    # -- queries (Zenoh's threads) -------------------------------------------------------------
    def _on_query(self, name: str) -> Callable[[zenoh.Query], None]:
        key = f"{self.prefix}/{name}"
        takes_payload = QUERIES[name]
        limit = self.settings.max_payload_bytes

        def answer(query: zenoh.Query) -> None:
            reply = _Reply(self, query)
            asked = str(query.key_expr)
            if asked != key:
                reply.refuse(
                    name,
                    f"the query's key expression {shown(asked)} is not exactly {key}: "
                    f"a command runs only on its exact key (send {key})",
                )
            else:
                size = 0 if query.payload is None else len(query.payload)
                if not takes_payload or size == 0:
                    self._handler(name, None, reply)
                elif size > limit:
                    reply.refuse(
                        name,
                        f"payload of {size} bytes is over the limit of {limit} bytes "
                        "(zenoh.max_payload_bytes); nothing was read",
                    )
                else:
                    assert query.payload is not None
                    self._handler(name, query.payload.to_bytes(), reply)

        return answer

    def _post_reply(self, query: zenoh.Query, ok: bool, message: Message) -> None:
        self._replies.put((query, ok, message))

    def _reply_later(self) -> None:
        while True:
            item = self._replies.get()
            if item is None:
                return
            query, ok, message = item
            _send(query, ok, message)

    # -- publishing -------------------------------------------------------------------------------
    def _run(self) -> None:
        next_open = time.monotonic()
        while True:
            if self._session is None and time.monotonic() >= next_open:
                next_open = time.monotonic() + self.REOPEN_PERIOD_S
                try:
                    self._open()
                except zenoh.ZError as exc:
                    self.open_error = str(exc)
            with self._lock:
                self._lock.wait(timeout=0.1)
                if self._closed:
                    return
                tick = self._latest if not self._latest_taken else None
                self._latest_taken = True
                events, self._events = self._events, []
                diagnostics = self._diagnostics
            now_ns = time.monotonic_ns()
            for event in events:
                self._put("event", event_message(event))
            if diagnostics is not None and self._diag_rate.due(now_ns):
                self._put("diagnostics", diagnostics)
            if tick is None:
                continue
            for name, message in self._messages.items():
                if self._rates[name].due(now_ns):
                    self._put(name, message(tick))

    def _put(self, name: str, message: Message) -> None:
        sent = False
        if self._session is not None:
            publisher = self._publishers[name]
            self._sent[name] += 1
            # The source (this session's id, the publisher, a sequence number) lets a client
            # drop samples that do not come from the daemon holding the robot's alive token.
            source = zenoh.SourceInfo(publisher.id, self._sent[name])
            try:
                publisher.put(encode(message), source_info=source)
                sent = True
            except zenoh.ZError:
                pass  # DROP congestion control: a put that cannot go out is lost, never retried
        with self._lock:  # the loop's offer() counts drops too
            if sent:
                self.published += 1
            else:
                self.dropped += 1

    # -- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        """Send the answers still waiting, undeclare everything and close the session, each
        within ``close_timeout_s``."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._lock.notify()
        self._replies.put(None)
        self._replier.join(timeout=self.settings.close_timeout_s)
        self._thread.join(timeout=self.settings.close_timeout_s)
        closer = threading.Thread(
            target=self._close_session, name="nfdrive-zenoh-close", daemon=True
        )
        closer.start()
        # session.close() can take seconds after a hung peer: never hold up the shutdown.
        closer.join(timeout=self.settings.close_timeout_s)

    def _close_session(self) -> None:
        if self._session is None:
            return
        try:
            if self._token is not None:
                self._token.undeclare()  # type: ignore[no-untyped-call]
            self._session.close()  # type: ignore[no-untyped-call]
        except zenoh.ZError:
            pass  # closing anyway; nothing left to save


class _Reply:
    """The :data:`Responder` of one query: called on the Zenoh thread that received it, it
    answers there; called from any other thread (the loop, later), it hands the answer to the
    link's reply thread. The query stays open until then."""

    __slots__ = ("_done", "_link", "_query", "_thread")

    def __init__(self, link: ZenohLink, query: zenoh.Query) -> None:
        self._link = link
        self._query = query
        self._done = False
        self._thread = threading.get_ident()

    def __call__(self, ok: bool, message: Message) -> None:
        if self._done:
            return
        self._done = True
        if threading.get_ident() == self._thread:
            _send(self._query, ok, message)
        else:
            self._link._post_reply(self._query, ok, message)

    def refuse(self, name: str, error: str) -> None:
        """An error reply for ``name``."""
        self(False, error_message(name, error))


def _send(query: zenoh.Query, ok: bool, message: Message) -> None:
    try:
        if ok:
            query.reply(query.key_expr, encode(message))
        else:
            query.reply_err(encode(message))
        query.drop()  # type: ignore[no-untyped-call]  # the final answer: the querier need not wait for its timeout
    except zenoh.ZError:
        pass  # the querier went away or timed out; there is nobody left to tell


def error_message(name: str, error: str) -> Message:
    """The error reply to a query, its text cut to :data:`MAX_ERROR_CHARS`."""
    if len(error) > MAX_ERROR_CHARS:
        error = error[: MAX_ERROR_CHARS - 3] + "..."
    return {"ok": False, "command": name, "error": error}


def clipped(text: str, limit: int = 48) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


def shown(value: object) -> str:
    """``repr(value)``, clipped."""
    return clipped(repr(value))


def parse_json_object(payload: bytes | None) -> dict[str, Any]:
    """A command's JSON payload as a dict (no payload -> empty dict).

    Raises ValueError for anything else; orjson refuses NaN and Infinity, which JSON has not.
    """
    if payload is None or not payload.strip():
        return {}
    try:
        value = orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        raise ValueError(f"payload is not JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"payload must be a JSON object, got {type(value).__name__}")  # noqa: TRY004
    return value
