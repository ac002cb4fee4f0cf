"""Who may talk on the fabric: the router's Zenoh access-control section, as a pure function.

`access_control(principals)` is the contract of the table at the top of
services/protocol/keys.py, built from that module's own functions so the keys and the
rules cannot drift apart (docs/design.md § *Who may talk on the fabric*).

Rules:
- A principal is a Zenoh user name (user/password authentication) and the common name of
  its TLS certificate (mutual TLS): `world`, `commander`, `faults` (the fault injector),
  `observer` (read-only taps and tools), `router` (a router linked to another: it relays
  everything under mrcf's keys), or a robot id. Each has exactly one
  subject and its own rules. The subject names both, and Zenoh matches a face to a
  subject only when every property listed matches: the password and the certificate of
  the same principal (a stolen password without its certificate, or a certificate with
  another's password, is no one). A router without mutual TLS drops the common names
  (services/protocol/fabric.py router_auth) and matches user names alone.
- `default_permission` is deny: whatever a rule does not allow is refused, a client
  without credentials cannot even open a session (the router's dictionary refuses it).
- Zenoh checks every message at the router, per face and per flow: *ingress* is what a
  principal sends into the router (its puts, queries, replies, declarations), *egress*
  what the router hands to it (the puts it subscribed to, the queries its queryables
  answer, the replies to its queries, the tokens it watches). A rule's key expression
  must include the message's key expression.
- Mission ids are only known at run time, and the router's rules are fixed when it
  starts, so a robot may subscribe to the coordination keys of any mission; what it may
  receive there is what is broadcast or addressed to it, and what it may publish there is
  under its own id only.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from typing import Any

from services.protocol import keys

WORLD, COMMANDER, FAULTS, OBSERVER, ROUTER = "world", "commander", "faults", "observer", "router"
SERVICES = (ROUTER, WORLD, COMMANDER, FAULTS, OBSERVER)
EVERYTHING = f"{keys.ROOT}/**"
# The trace keys (services/protocol/tracelog.py): only the recorder reads them.
TRACE_STREAMS = (keys.EVENTS_ALL, keys.WORLD_EVENTS)
TRACE_QUERIES = (keys.TRACE_QUERY_ALL, keys.WORLD_TRACE)
# What an observer hears: every key of keys.py's table but the trace keys.
OBSERVED = (
    keys.SPEC_ALL,
    keys.STATE_ALL,
    keys.kill("*"),
    f"{keys.ROOT}/coord/**",
    keys.EFFORT_ALL,
    keys.WORLD_STATE,
    keys.FAULT_RULES,
    keys.MISSION_CURRENT,
)
# A robot id as the mission model allows it: one wildcard-free key chunk.
ROBOT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")

# The message kinds of Zenoh's access control, grouped by what a principal does.
PUBLISH = ("put",)
SUBSCRIBE_IN = ("declare_subscriber",)
SUBSCRIBE_OUT = ("put", "delete")
QUERY_IN = ("query",)
ANSWER_IN = ("declare_queryable", "reply")
ANSWER_OUT = ("query",)
TOKEN_IN = ("liveliness_token",)
WATCH_IN = ("declare_liveliness_subscriber", "liveliness_query")
WATCH_OUT = ("liveliness_token", "reply")


class Grants:
    """One principal's rules: (flow, messages, key expressions) triples."""

    def __init__(self) -> None:
        self.rules: list[tuple[str, tuple[str, ...], tuple[str, ...]]] = []

    def add(self, flow: str, messages: Sequence[str], key_exprs: Iterable[str]) -> Grants:
        exprs = tuple(key_exprs)
        if exprs:
            self.rules.append((flow, tuple(messages), exprs))
        return self

    def publish(self, *key_exprs: str) -> Grants:
        """Put on these keys, and learn who subscribes (a declared publisher sends only
        while the router has told it of a matching subscriber, whose key expression, such
        as `mrcf/robot/*/spec` or an observer's `mrcf/**`, is wider than the key)."""
        self.add("ingress", PUBLISH, key_exprs)
        return self.add("egress", ("declare_subscriber",), [EVERYTHING])

    def subscribe(self, *key_exprs: str) -> Grants:
        self.add("ingress", SUBSCRIBE_IN, key_exprs)
        return self.add("egress", SUBSCRIBE_OUT, key_exprs)

    def query(self, *key_exprs: str) -> Grants:
        self.add("ingress", QUERY_IN, key_exprs)
        self.add("egress", ("reply",), key_exprs)
        return self.add("egress", ("declare_queryable",), [EVERYTHING])

    def answer(self, *key_exprs: str) -> Grants:
        self.add("ingress", ANSWER_IN, key_exprs)
        return self.add("egress", ANSWER_OUT, key_exprs)

    def token(self, *key_exprs: str) -> Grants:
        return self.add("ingress", TOKEN_IN, key_exprs)

    def watch(self, *key_exprs: str) -> Grants:
        self.add("ingress", WATCH_IN, key_exprs)
        return self.add("egress", WATCH_OUT, key_exprs)


def robot_grants(robot: str) -> Grants:
    """A robot: its own keys only; it hears broadcasts, what is addressed to it, the world's
    state, the fault rules, its own kill order, and who is alive."""
    broadcast, directed = keys.coord_inbox("*", robot)
    return (
        Grants()
        .token(keys.alive(robot))
        .publish(
            keys.spec(robot),
            keys.state(robot),
            keys.events(robot),
            keys.effort(robot),
            keys.coord("*", robot, "*"),
            keys.coord_region("*", robot, None),
        )
        .answer(keys.mission_query(robot), keys.control_query(robot), keys.trace_query(robot))
        .subscribe(
            broadcast,
            directed,
            keys.coord_region("*", "*", None),
            keys.WORLD_STATE,
            keys.FAULT_RULES,
            keys.kill(robot),
        )
        .watch(keys.ALIVE_ALL)
    )


def world_grants() -> Grants:
    return (
        Grants()
        .publish(keys.WORLD_STATE, keys.WORLD_EVENTS)
        .answer(keys.WORLD_MISSION, keys.WORLD_CONTROL, keys.WORLD_TRACE)
        .subscribe(keys.EFFORT_ALL)
        .watch(keys.ALIVE_ALL)
    )


def commander_grants() -> Grants:
    """The commander alone distributes, starts and aborts (queries), announces the
    current mission, and records the traces (it alone reads the trace keys)."""
    return (
        Grants()
        .publish(keys.MISSION_CURRENT)
        .query(
            keys.mission_query("*"),
            keys.control_query("*"),
            keys.WORLD_MISSION,
            keys.WORLD_CONTROL,
            *TRACE_QUERIES,
        )
        .subscribe(keys.SPEC_ALL, keys.STATE_ALL, keys.WORLD_STATE, *TRACE_STREAMS)
        .watch(keys.ALIVE_ALL)
    )


def faults_grants() -> Grants:
    """The fault injector alone publishes fault rules and kill orders."""
    return (
        Grants()
        .publish(keys.FAULT_RULES, keys.kill("*"))
        .subscribe(keys.FAULT_RULES, keys.SPEC_ALL, keys.MISSION_CURRENT)
        .watch(keys.ALIVE_ALL)
    )


def observer_grants() -> Grants:
    """Read-only: hear everything but the trace keys, watch liveliness, publish and query
    nothing."""
    return Grants().subscribe(*OBSERVED).watch(EVERYTHING)


# Every message kind, for a router linked to another (two sites): it relays its clients'.
RELAYED = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


def router_grants() -> Grants:
    """Another router (the `router` principal dialling in: the two sites of
    compose.sites.yaml): it carries its own clients' traffic, which its own access control
    checked at their faces, so it may send and receive every message on mrcf's keys. A
    single router never meets this subject: no client has the router's credentials."""
    return Grants().add("ingress", RELAYED, [EVERYTHING]).add("egress", RELAYED, [EVERYTHING])


def grants(principal: str) -> Grants:
    """The rules of one principal."""
    fixed = {
        WORLD: world_grants,
        COMMANDER: commander_grants,
        FAULTS: faults_grants,
        OBSERVER: observer_grants,
        ROUTER: router_grants,
    }
    if principal in fixed:
        return fixed[principal]()
    if not ROBOT_ID.fullmatch(principal):
        raise ValueError(f"not a principal: {principal!r} (a service name or a robot id)")
    return robot_grants(principal)


def access_control(principals: Iterable[str], cert_common_names: bool = True) -> dict[str, Any]:
    """The router's `access_control` config section for exactly these principals; each
    subject by user name and, with `cert_common_names`, by certificate common name too."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for principal in dict.fromkeys(principals):
        ids = []
        for n, (flow, messages, key_exprs) in enumerate(grants(principal).rules):
            rule_id = f"{principal}-{n}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": list(messages),
                    "key_exprs": list(key_exprs),
                }
            )
        if not ids:
            continue
        subject: dict[str, Any] = {"id": principal, "usernames": [principal]}
        if cert_common_names:
            subject["cert_common_names"] = [principal]
        if principal == ROUTER:
            # Another router, by its certificate alone: user-password authentication is
            # the dialler's only, so the router that was dialled is known to the dialler by
            # the certificate it presented (verified against the project CA, for the host
            # name dialled) and by no user name. Without certificates no router is
            # admitted as one (router_auth drops the subject).
            subject = {"id": principal}
            if cert_common_names:
                subject["cert_common_names"] = [principal]
        subjects.append(subject)
        policies.append({"id": principal, "rules": ids, "subjects": [principal]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
