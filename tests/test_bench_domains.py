"""MTSP and joint-skill domains end to end on small instances, with the validator."""

from __future__ import annotations

import random

from robot_agent.core.auction import select_covering
from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.bench.instances import TspInstance, tours_problems
from services.lab.bench.mtsp import run_mtsp
from services.lab.bench.solvers import ssi_auction
from services.lab.validator import validate


def _inst(n: int = 16, seed: int = 3) -> TspInstance:
    rng = random.Random(seed)
    return TspInstance("rand", tuple((rng.uniform(0, 100), rng.uniform(0, 100)) for _ in range(n)))


def test_mtsp_valid_and_deterministic() -> None:
    inst = _inst()
    for objective in ("minsum", "minmax"):
        for loss in (0.0, 0.3):
            a = run_mtsp(inst, 3, objective, seed=1, loss=loss)
            b = run_mtsp(inst, 3, objective, seed=1, loss=loss)
            assert a.valid, a.problems
            assert a.tours == b.tours and a.cost == b.cost
            assert not tours_problems(inst, a.tours, 3)


def test_mtsp_with_a_robot_failure_completes() -> None:
    r = run_mtsp(_inst(20), 3, "minsum", seed=2, loss=0.2, kills=(("s2", 5),))
    assert not [p for p in r.problems if p.startswith("[")], r.problems


def test_ssi_baseline_valid() -> None:
    inst = _inst()
    for objective in ("minsum", "minmax"):
        assert not tours_problems(inst, ssi_auction(inst, 4, objective), 4)


def test_select_covering() -> None:
    caps = {"a": frozenset({"x"}), "b": frozenset({"y"}), "c": frozenset({"x", "y"})}
    assert select_covering({"a": 1.0, "b": 2.0, "c": 5.0}, 2, frozenset({"x", "y"}), caps) == (
        "a",
        "b",
    )
    assert select_covering({"a": 1.0, "c": 5.0}, 1, frozenset({"x", "y"}), caps) == ("c",)
    assert select_covering({"a": 1.0}, 1, frozenset({"x", "y"}), caps) is None


def _joint_mission() -> MissionSpec:
    tasks = (
        Task("t1", "j", frozenset(), 2, (10.0, 10.0), 3, jointcap=frozenset({"x", "y"})),
        Task("t2", "j", frozenset(), 1, (20.0, 5.0), 2, ("t1",), jointcap=frozenset({"y"})),
    )
    team = (
        RobotSpec("r1", frozenset({"x"}), 1.0, (0.0, 0.0)),
        RobotSpec("r2", frozenset({"x"}), 1.0, (1.0, 0.0)),
        RobotSpec("r3", frozenset({"y"}), 1.0, (30.0, 0.0)),
    )
    return MissionSpec("joint", tasks, team)


def test_joint_skill_mission_valid() -> None:
    m = _joint_mission()
    for seed in range(5):
        for loss in (0.0, 0.3):
            res = run_sim(m, SimConfig(seed=seed, loss=loss))
            assert res.completed
            assert validate(m, res.trace) == []


def test_validator_flags_uncovered_progress() -> None:
    m = _joint_mission()
    trace = [
        {
            "ev": "start",
            "step": 0,
            "mission": "joint",
            "seed": 0,
            "loss": 0.0,
            "robots": ["r1", "r2", "r3"],
            "tasks": ["t1", "t2"],
        },
        {
            "ev": "work",
            "step": 1,
            "task": "t1",
            "robots": ["r1", "r2"],
            "counted": ["r1", "r2"],
            "progress": 1,
        },
    ]
    rules = {v.rule for v in validate(m, trace)}
    assert "joint_skill" in rules
