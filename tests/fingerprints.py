"""The simulator's behaviour, fingerprinted: sha256 of the traces of a fixed set of runs.

A refactor of the core, the simulator or the trace format must leave every one of these
byte-identical (tests/test_trace_fingerprints.py checks them against
tests/trace_fingerprints.json). The runs cover the shipped missions under loss, kills and
malfunctions, a generated large team (the neighbourhood protocol), and the MTSP and MRTA
planner domains. The shipped missions and the large team run the paper strategy
(`planner_factory("paper", ...)`: no planner), as every run did before the strategy
switch; the MTSP and MRTA runs use their domains' planners.

    .venv/bin/python -m tests.fingerprints            # print the fingerprints as JSON
    .venv/bin/python -m tests.fingerprints --check    # compare with the recorded ones

Only a change that means to change behaviour may re-record them (`--write`), and its
commit says why.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path

from robot_agent.core.model import MissionSpec, RobotSpec
from robot_agent.core.strategy import planner_factory
from robot_agent.sim.runner import PlannerFactory, SimConfig, run_sim
from services.lab.bench.instances import read_mrta, read_tsplib
from services.lab.bench.mrta import mrta_mission, mrta_planner
from services.lab.bench.mtsp import mtsp_mission
from services.lab.bench_deploy import generated_mission
from services.protocol.mission import load_mission, parse_mission
from services.protocol.trace import dumps

ROOT = Path(__file__).resolve().parent.parent
RECORDED = Path(__file__).with_name("trace_fingerprints.json")

Run = Callable[[], tuple[MissionSpec, SimConfig, PlannerFactory | None]]


def _mission(name: str) -> MissionSpec:
    return load_mission(ROOT / "missions" / f"{name}.json").to_spec()


def _paper(spec: MissionSpec) -> PlannerFactory | None:
    """The paper strategy's planners: none (the paper's greedy cost)."""
    return planner_factory("paper", spec.team, spec.tasks)


def _shipped(name: str, **config: object) -> Run:
    def run() -> tuple[MissionSpec, SimConfig, PlannerFactory | None]:
        spec = _mission(name)
        return spec, SimConfig(record_poses=True, **config), _paper(spec)  # type: ignore[arg-type]

    return run


def _large_team() -> tuple[MissionSpec, SimConfig, PlannerFactory | None]:
    spec = parse_mission(generated_mission(30, 150, seed=7)).to_spec()
    config = SimConfig(seed=2, loss=0.2, kills=(("r3", 80),), max_steps=8000, record_poses=True)
    return spec, config, _paper(spec)


def _mtsp(objective: str, loss: float) -> Run:
    def run() -> tuple[MissionSpec, SimConfig, PlannerFactory | None]:
        from robot_agent.core.domains.mtsp import MtspPlanner

        inst = read_tsplib(ROOT / "benchmarks" / "mtsplib" / "eil51.tsp")
        mission, _ = mtsp_mission(inst, 3)
        team = [(r.id, r.start) for r in mission.team]

        def planner(spec: RobotSpec) -> MtspPlanner:
            return MtspPlanner(spec.id, team, mission.tasks, inst.coords[0], objective)

        kills = (("s2", 60),) if loss else ()
        config = SimConfig(seed=1, loss=loss, kills=kills, max_steps=20000, record_poses=True)
        return mission, config, planner

    return run


def _mrta(loss: float) -> Run:
    def run() -> tuple[MissionSpec, SimConfig, PlannerFactory | None]:
        inst = read_mrta(
            ROOT / "benchmarks" / "mrta-precedence" / "problem_instance_1p_000000.json"
        )
        mission = mrta_mission(inst)
        config = SimConfig(seed=3, loss=loss, max_steps=20000, record_poses=True)
        return mission, config, mrta_planner(inst, mission)

    return run


RUNS: dict[str, Run] = {
    "construction-9 lossless": _shipped("construction-9", seed=1),
    "construction-9 loss 0.2, kill r7@40": _shipped(
        "construction-9", seed=1, loss=0.2, kills=(("r7", 40),)
    ),
    "construction-9 loss 0.5, kills r6@30 r2@60, malfunction r4@20": _shipped(
        "construction-9",
        seed=4,
        loss=0.5,
        kills=(("r6", 30), ("r2", 60)),
        malfunctions=(("r4", 20),),
    ),
    "construction-9 loss 0.3, delay 2": _shipped("construction-9", seed=9, loss=0.3, delay=2),
    "warehouse-5 lossless": _shipped("warehouse-5", seed=0),
    "warehouse-5 loss 0.4, kill w2@25, malfunction w3@10": _shipped(
        "warehouse-5", seed=5, loss=0.4, kills=(("w2", 25),), malfunctions=(("w3", 10),)
    ),
    "generated 30 robots 150 tasks, loss 0.2, kill r3@80": _large_team,
    "mtsp eil51 m3 minsum lossless": _mtsp("minsum", 0.0),
    "mtsp eil51 m3 minmax loss 0.3, kill s2@60": _mtsp("minmax", 0.3),
    "mrta 1p_000000 lossless": _mrta(0.0),
    "mrta 1p_000000 loss 0.3": _mrta(0.3),
}


def fingerprint(name: str) -> str:
    mission, config, planner = RUNS[name]()
    result = run_sim(mission, config, planner=planner)
    return hashlib.sha256(dumps(result.trace).encode()).hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fingerprints")
    ap.add_argument("--check", action="store_true", help="compare with the recorded ones")
    ap.add_argument("--write", action="store_true", help="record them (a behaviour change)")
    args = ap.parse_args(argv)
    prints = {name: fingerprint(name) for name in RUNS}
    if args.write:
        RECORDED.write_text(json.dumps(prints, indent=2) + "\n")
    if args.check:
        recorded = json.loads(RECORDED.read_text())
        differ = [n for n in prints if recorded.get(n) != prints[n]]
        for n in differ:
            print(f"differs: {n}", file=sys.stderr)
        print("ok" if not differ else f"{len(differ)} of {len(prints)} differ")
        return 1 if differ else 0
    print(json.dumps(prints, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
