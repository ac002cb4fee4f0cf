"""The Zenoh key-expression layout of an mrcf deployment: every key in one place.

Rules:
- Everything lives under `mrcf/`. Robot, mission and task ids are restricted by the mission
  model to `[A-Za-z0-9][A-Za-z0-9_.-]*`, so they are always single, wildcard-free chunks.
- Coordination messages go to `mrcf/coord/{mission}/{src}/{dst}`, `dst = all` for a
  broadcast. An agent subscribes to `.../*/all` and `.../*/{itself}`: directed messages
  never reach the others.
- A large team's task broadcasts (offers, awards, cancels, terminations, completions) go
  to `mrcf/coord/{mission}/{src}/all/{region}` instead, once per region they concern
  (`robot_agent/core/regions.py`), and each agent subscribes to the regions it hears:
  Zenoh does not carry them to robots far away.
- Distribution and control use query/reply, so the sender gets an acknowledgement (or a
  timeout) per robot: `mrcf/robot/{id}/mission` and `mrcf/robot/{id}/control`.
- Traces travel over the fabric (services/protocol/tracelog.py): the events keys and the
  trace queries are the *trace keys*, and only the recorder (the commander) may read
  them.
- Presence is a liveliness token, `mrcf/alive/{id}`: it vanishes within milliseconds when
  the agent's process dies, and when its lease runs out if it hangs.

| key | publisher | payload (services.protocol.wire) |
|---|---|---|
| mrcf/alive/{robot} | agent (liveliness token) | none |
| mrcf/robot/{robot}/spec | agent, at start and every few seconds | RobotAnnounce |
| mrcf/robot/{robot}/state | agent, every tick | RobotState |
| mrcf/robot/{robot}/events | agent, on role change or warning | AgentEvents |
| mrcf/robot/{robot}/trace | agent queryable; the recorder queries | TracePull -> TraceLines |
| mrcf/robot/{robot}/mission | agent queryable; commander queries | MissionPackage -> Ack |
| mrcf/robot/{robot}/control | agent queryable; commander queries | Control -> Ack |
| mrcf/robot/{robot}/kill | fault injector (container deployments) | KillOrder |
| mrcf/coord/{mission}/{src}/{dst} | agents | a core message (wire.encode_message) |
| mrcf/coord/{mission}/{src}/all/{region} | agents of a large team | a task broadcast |
| mrcf/world/mission | world queryable; commander queries | MissionPackage -> Ack |
| mrcf/world/control | world queryable; commander queries | Control -> Ack |
| mrcf/world/effort/{robot} | agent executor, every tick | Effort |
| mrcf/world/state | world, every tick | WorldState |
| mrcf/world/events | world, when something happens | WorldEvents |
| mrcf/world/trace | world queryable; the recorder queries | TracePull -> TraceLines |
| mrcf/faults/rules | fault injector, on change and every second | FaultRules |
| mrcf/mission/current | commander, on change and every second | MissionAnnounce |
"""

from __future__ import annotations

ROOT = "mrcf"
BROADCAST = "all"


def alive(robot: str) -> str:
    return f"{ROOT}/alive/{robot}"


ALIVE_ALL = f"{ROOT}/alive/*"


def spec(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/spec"


SPEC_ALL = f"{ROOT}/robot/*/spec"


def state(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/state"


STATE_ALL = f"{ROOT}/robot/*/state"


def events(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/events"


EVENTS_ALL = f"{ROOT}/robot/*/events"


def mission_query(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/mission"


def control_query(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/control"


def trace_query(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/trace"


TRACE_QUERY_ALL = f"{ROOT}/robot/*/trace"


def kill(robot: str) -> str:
    return f"{ROOT}/robot/{robot}/kill"


def coord(mission: str, src: str, dst: str | None) -> str:
    return f"{ROOT}/coord/{mission}/{src}/{dst or BROADCAST}"


def coord_inbox(mission: str, robot: str) -> tuple[str, str]:
    """The two subscriptions of an agent: broadcasts, and messages addressed to it."""
    return f"{ROOT}/coord/{mission}/*/{BROADCAST}", f"{ROOT}/coord/{mission}/*/{robot}"


def coord_region(mission: str, src: str, region: tuple[int, int] | None) -> str:
    """A large team's task broadcast to one region; with `src="*"` an agent's
    subscription to it, and with `region=None` to every region."""
    chunk = "*" if region is None else f"{region[0]}_{region[1]}"
    return f"{ROOT}/coord/{mission}/{src}/{BROADCAST}/{chunk}"


def coord_all(mission: str) -> str:
    return f"{ROOT}/coord/{mission}/**"


def effort(robot: str) -> str:
    return f"{ROOT}/world/effort/{robot}"


EFFORT_ALL = f"{ROOT}/world/effort/*"
WORLD_MISSION = f"{ROOT}/world/mission"
WORLD_CONTROL = f"{ROOT}/world/control"
WORLD_STATE = f"{ROOT}/world/state"
WORLD_EVENTS = f"{ROOT}/world/events"
WORLD_TRACE = f"{ROOT}/world/trace"
FAULT_RULES = f"{ROOT}/faults/rules"
MISSION_CURRENT = f"{ROOT}/mission/current"


def robot_of(key: str) -> str:
    """The robot id in `mrcf/alive/{id}`, `mrcf/robot/{id}/...` or `mrcf/world/effort/{id}`."""
    parts = key.split("/")
    if len(parts) >= 3 and parts[1] in ("alive", "robot"):
        return parts[2]
    if len(parts) >= 4 and parts[1] == "world":
        return parts[3]
    raise ValueError(f"no robot id in key {key!r}")
