"""Where a replay comes from: a simulator trace file or a deployment's trace directory.

Rules:
- A file is a `mrcf sim --trace` JSON-lines trace; its mission is --mission, else the
  mission file under ./missions/ or the project's missions/ whose "name" is the trace's
  start event's. A directory is a deployment trace: its mission and roster come from
  --mission, else the commander's store beside it (DATA_DIR/commander.sqlite, which also
  gives tick and seed; the roster through services.protocol.wire.RosterEntry), else the
  missions/ file named like the directory without its 8-hex-digit suffix. The tick is
  --tick, else the store's, else 0.1 s.
- Message counters: a trace records none, so for a simulator trace the run is simulated
  again from its start event (seed, loss) and its kills and malfunctions; when that
  reproduces the trace exactly (the simulator is deterministic), per-step sent and
  received counts per robot and the dropped total come from that run. Otherwise (another
  --delay, a deployment) counters are null and the page shows "-".
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from robot_agent.core import model as core
from services.protocol.deploy_trace import merge
from services.protocol.mission import Mission, MissionError, load_mission, parse_mission
from services.protocol.trace import Event, loads
from services.protocol.wire import RosterEntry

ROOT = Path(__file__).resolve().parents[3]
DEFAULT_TICK_S = 0.1
_SUFFIX = re.compile(r"-[0-9a-f]{8}$")

if TYPE_CHECKING:
    from robot_agent.sim.runner import PlannerFactory, SimConfig


class ReplayError(Exception):
    """A trace or mission that cannot be replayed; the message says why."""


@dataclass
class Counters:
    """Cumulative per-step message counters of a re-simulated run (see the module rules)."""

    robots: list[str]
    sent: list[list[int]]  # [step][robot index], after the step
    received: list[list[int]]
    dropped: list[int]  # [step], every robot together

    def at(self, step: int) -> int:
        return max(0, min(step, len(self.dropped) - 1))


@dataclass
class ReplaySource:
    mission_id: str
    mission: Mission
    spec: core.MissionSpec
    trace: list[Event]
    tick_s: float = DEFAULT_TICK_S
    seed: int = 0
    origin: str = ""
    counters: Counters | None = None

    def definition(self) -> dict[str, Any]:
        """The mission as GET /api/v1/dashboard/missions/{id} shows it."""
        out = self.mission.model_dump(mode="json", exclude_none=True)
        out["team"] = [
            RosterEntry.of(r).model_dump(mode="json", exclude={"v"}) for r in self.spec.team
        ]
        return out


def _find_mission(name: str) -> Path | None:
    for folder in (Path.cwd() / "missions", ROOT / "missions"):
        if not folder.is_dir():
            continue
        exact = folder / f"{name}.json"
        if exact.is_file():
            return exact
        for path in sorted(folder.glob("*.json")):
            try:
                if json.loads(path.read_text(encoding="utf-8")).get("name") == name:
                    return path
            except (OSError, ValueError, AttributeError):
                continue
    return None


def _load_file(path: Path, mission_file: Path | None) -> tuple[Mission, list[Event]]:
    try:
        trace = loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror}") from None
    except ValueError as exc:
        raise ReplayError(f"{path}: not a JSON-lines trace: {exc}") from None
    if not trace or trace[0].get("ev") != "start":
        raise ReplayError(f"{path}: a trace starts with a 'start' event (mrcf sim --trace)")
    name = str(trace[0].get("mission", ""))
    found = mission_file or _find_mission(name)
    if found is None:
        raise ReplayError(
            f"{path}: no mission file named {name!r} under missions/; give it with --mission"
        )
    return load_mission(found), trace


def _load_dir(
    path: Path, mission_file: Path | None
) -> tuple[Mission, list[core.RobotSpec] | None, float | None, int]:
    """The mission, roster, tick and seed of a deployment's trace directory."""
    store_file = path.parent.parent / "commander.sqlite"
    if mission_file is None and store_file.is_file():
        from mission_commander.store import Store, StoreError

        try:
            store = Store(store_file)
        except (StoreError, OSError) as exc:
            raise ReplayError(f"{store_file}: {exc}") from None
        try:
            row = store.get_mission(path.name)
        finally:
            store.close()
        if row is not None:
            mission = parse_mission(row.body, f"{store_file}:{path.name}")
            try:
                entries = [RosterEntry.model_validate(r) for r in row.package.get("roster", [])]
            except ValidationError as exc:
                raise ReplayError(f"{store_file}: the roster of {path.name}: {exc}") from None
            roster = [r.to_core() for r in entries]
            tick = row.package.get("tick_s")
            return (
                mission,
                roster or None,
                float(tick) if tick else None,
                int(row.package.get("seed", 0)),
            )
    name = _SUFFIX.sub("", path.name)
    found = mission_file or _find_mission(name)
    if found is None:
        raise ReplayError(
            f"{path}: no commander store beside it and no mission file named {name!r} under"
            " missions/; give it with --mission"
        )
    return load_mission(found), None, None, 0


def load_source(
    path: str | Path, mission_file: str | Path | None = None, tick_s: float | None = None
) -> ReplaySource:
    """A trace file or deployment trace directory, ready to replay (see the module rules)."""
    path = Path(path)
    given = Path(mission_file) if mission_file else None
    try:
        if path.is_dir():
            if not (path / "world.jsonl").exists():
                raise ReplayError(f"{path}: no world.jsonl, not a deployment trace directory")
            mission, roster, stored_tick, seed = _load_dir(path, given)
            spec = mission.to_spec(team=roster)
            trace = merge(spec, path, seed=seed)
            source = ReplaySource(
                path.name, mission, spec, trace, tick_s or stored_tick or DEFAULT_TICK_S, seed
            )
            source.origin = f"deployment trace {path}"
            return source
        if not path.exists():
            raise ReplayError(f"{path}: no such trace file or directory")
        mission, trace = _load_file(path, given)
        spec = mission.to_spec()
        start = trace[0]
        named = sorted(str(r) for r in start.get("robots", []))
        team = sorted(r.id for r in spec.team)
        if named and named != team:
            raise ReplayError(
                f"{path}: the trace's robots {named} are not the mission's team {team}"
            )
        seed = int(start.get("seed", 0))
        source = ReplaySource(
            f"{mission.name}-replay", mission, spec, trace, tick_s or DEFAULT_TICK_S, seed
        )
        source.origin = f"simulator trace {path}"
        source.counters = resimulate(spec, trace)
        return source
    except MissionError as exc:
        raise ReplayError(str(exc)) from None


def resimulate(spec: core.MissionSpec, trace: Sequence[Event]) -> Counters | None:
    """Per-step message counters from running the simulator again, if it reproduces `trace`
    with one of the strategies (the mission's first; a trace does not name its own)."""
    from robot_agent.core.model import STRATEGIES
    from robot_agent.core.strategy import planner_factory, strategy_of
    from robot_agent.sim.runner import SimConfig

    start, end = trace[0], trace[-1]
    if start.get("ev") != "start" or end.get("ev") != "end" or "seed" not in start:
        return None
    try:
        config = SimConfig(
            seed=int(start["seed"]),
            loss=float(start.get("loss", 0.0)),
            kills=tuple((str(e["robot"]), int(e["step"])) for e in trace if e["ev"] == "kill"),
            malfunctions=tuple(
                (str(e["robot"]), int(e["step"])) for e in trace if e["ev"] == "malfunction"
            ),
            max_steps=int(end["step"]),
            record_poses=any(e["ev"] == "pose" for e in trace),
        )
    except (ValueError, KeyError, TypeError):
        return None
    first = strategy_of(spec.strategy)
    wanted = json.loads(json.dumps(list(trace)))
    for strategy in sorted(STRATEGIES, key=lambda s: s != first):
        counters = _rerun(spec, config, planner_factory(strategy, spec.team, spec.tasks), wanted)
        if counters is not None:
            return counters
    return None


def _rerun(
    spec: core.MissionSpec, config: SimConfig, planner: PlannerFactory | None, wanted: list[Any]
) -> Counters | None:
    from robot_agent.sim.runner import Simulation

    try:
        sim = Simulation(spec, config, planner=planner)
    except (ValueError, KeyError, TypeError):
        return None
    robots = sim.order
    received = dict.fromkeys(robots, 0)
    take = sim.network.take

    def counting_take(step: int, robot: str) -> list[Any]:
        got = take(step, robot)
        received[robot] += len(got)
        return got

    sim.network.take = counting_take  # type: ignore[method-assign]
    counters = Counters(robots, [], [], [])
    while not sim.done and sim.now < config.max_steps:
        sim.step()
        counters.sent.append([sim.network.sent_by[r] for r in robots])
        counters.received.append([received[r] for r in robots])
        counters.dropped.append(sim.network.dropped)
    sim.result()
    if json.loads(json.dumps(sim.trace)) != wanted:
        return None
    if not counters.dropped:
        counters.sent.append([0] * len(robots))
        counters.received.append([0] * len(robots))
        counters.dropped.append(0)
    return counters
