"""The daemons' key space on Zenoh and who may do what in it: the access-control rules of a
daemon and of a fleet's router.

Every key lives under ``nfdrive/<robot_id>/``. The daemon publishes ``TELEMETRY``, holds one
liveliness token ``alive/<zid>`` (its session id, so that a client can tell the daemon's
replies and samples from anyone else's) and answers ``QUERIES``, each on its exact key only.

Roles, enforced by Zenoh's ACL (deny by default) on the node the others connect to (the daemon
itself, or the router of a fleet):

=========  ==================================================================================
daemon     publishes its telemetry, declares its ``alive`` token and its queryables, replies;
           nobody else may do any of these on its keys
operator   subscribes to everything, asks ``status`` and sends every command and ``params``
viewer     subscribes to everything and asks ``status``; nothing else
=========  ==================================================================================

Queries are allowed on exact keys only, one rule per key: the ACL allows a message when one
rule's key expression *includes* the message's (Zenoh's ``policy_decision_point`` in
``zenoh/src/net/routing/interceptor/authorization.rs``, ``nodes_including``), so a wildcard
query such as ``nfdrive/r1/cmd/*`` or ``nfdrive/**`` is included in no rule and is denied before
it fans out to several commands. Subscriptions and liveliness queries may use wildcards: they
only read, and what they can receive is limited by the egress rules.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from nfdrive.io.messages import Message

#: Messages the daemon publishes, as ``nfdrive/<robot_id>/<name>``.
TELEMETRY = ("state", "field", "scan", "diagnostics", "event")
#: Queries the daemon answers, as ``nfdrive/<robot_id>/<name>``: whether each takes a payload.
#: A payload sent where none is expected is ignored (never read or parsed).
QUERIES: dict[str, bool] = {
    "cmd/goal": True,
    "cmd/stop": False,
    "cmd/resume": False,
    "cmd/estop": False,
    "cmd/reset": False,
    "status": False,
    "params": True,
}
#: What a viewer may ask; an operator may ask every query.
VIEWER_QUERIES = ("status",)
#: Liveliness tokens of every daemon: ``nfdrive/<robot_id>/alive/<zid>``.
ALIVE_PATTERN = "nfdrive/*/alive/*"

_WATCH = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")


def robot_prefix(robot_id: str) -> str:
    """``nfdrive/<robot_id>``."""
    return f"nfdrive/{robot_id}"


def alive_key(robot_id: str, zid: str) -> str:
    """The liveliness token of the daemon of ``robot_id`` whose session id is ``zid``."""
    return f"{robot_prefix(robot_id)}/alive/{zid}"


def _rule(rule_id: str, messages: Sequence[str], flow: str, keys: Iterable[str]) -> Message:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(keys),
    }


def _query_keys(robots: Sequence[str], names: Sequence[str]) -> list[str]:
    return [f"{robot_prefix(r)}/{name}" for r in robots for name in names]


def _reader_rules(robot: str, robots: Sequence[str]) -> tuple[list[Message], list[Message]]:
    """(viewer rules, operator rules) on the node they connect to; ``robot`` is one id or ``*``
    in telemetry keys, ``robots`` the ids whose queries are answered here."""
    base = robot_prefix(robot)
    telemetry = _rule(
        "telemetry-out",
        ["put"],
        "egress",
        [f"{base}/{name}" for name in TELEMETRY],
    )
    tokens = _rule("alive-out", ["liveliness_token"], "egress", [f"{base}/alive/*"])
    watch = _rule("watch-in", _WATCH, "ingress", ["nfdrive/**"])

    def asking(role: str, names: Sequence[str]) -> list[Message]:
        keys = _query_keys(robots, names)
        return [
            _rule(f"{role}-query-in", ["query"], "ingress", keys),
            _rule(f"{role}-answer-out", ["reply", "declare_queryable"], "egress", keys),
        ]

    common = [telemetry, tokens, watch]
    return common + asking("viewer", VIEWER_QUERIES), common + asking("operator", tuple(QUERIES))


def _policies(
    rules_by_subject: dict[str, tuple[Sequence[str], list[Message]]],
) -> Message:
    """An ACL from {subject id: (user names, rules)}; rule ids are made unique per subject."""
    rules: list[Message] = []
    subjects: list[Message] = []
    policies: list[Message] = []
    for subject, (users, subject_rules) in rules_by_subject.items():
        if not users:
            continue
        subjects.append({"id": subject, "usernames": list(users)})
        ids = []
        for rule in subject_rules:
            rule = {**rule, "id": f"{subject}:{rule['id']}"}
            rules.append(rule)
            ids.append(rule["id"])
        policies.append({"id": subject, "rules": ids, "subjects": [subject]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def daemon_acl(robot_id: str, operators: Sequence[str], viewers: Sequence[str]) -> Message:
    """The ACL of a daemon that sessions connect to directly (peer or router mode)."""
    viewing, operating = _reader_rules(robot_id, [robot_id])
    return _policies({"operators": (operators, operating), "viewers": (viewers, viewing)})


def router_acl(daemons: Sequence[str], operators: Sequence[str], viewers: Sequence[str]) -> Message:
    """The ACL of a fleet's router. Each user in ``daemons`` is the daemon of the robot of the
    same id and may publish and answer only under ``nfdrive/<its user>/``."""
    viewing, operating = _reader_rules("*", list(daemons))
    table: dict[str, tuple[Sequence[str], list[Message]]] = {
        "operators": (operators, operating),
        "viewers": (viewers, viewing),
    }
    for robot in daemons:
        base = robot_prefix(robot)
        keys = _query_keys([robot], tuple(QUERIES))
        table[f"daemon-{robot}"] = (
            [robot],
            [
                _rule("telemetry-in", ["put"], "ingress", [f"{base}/{n}" for n in TELEMETRY]),
                _rule("alive-in", ["liveliness_token"], "ingress", [f"{base}/alive/*"]),
                _rule("answer-in", ["declare_queryable", "reply"], "ingress", keys),
                _rule("query-out", ["query"], "egress", keys),
                # who subscribes: the daemon (a client) publishes only where someone listens
                _rule("watch-out", _WATCH, "egress", ["nfdrive/**"]),
            ],
        )
    return _policies(table)
