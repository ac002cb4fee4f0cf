"""Seeded streams of arriving tasks: what every system of `mrcf bench online` is given.

Rules:
- One stream is fixed by (seed, rate, duration): one `random.Random` seeded from the
  three (`f"online:{seed}:{float(rate)!r}:{duration}"`) draws everything, in a fixed
  order, so the same arguments give the same stream.
- The field is FIELD x FIELD; the team TEAM robots, each with 1 to 3 of SKILLS and a
  speed of SPEEDS, placed uniformly; every skill is held by at least three of them.
- Arrivals are a Poisson process of `rate` tasks per 100 steps: the first task at step 0
  (known from the start: the plan strategy's planner cannot start from no task at all,
  see docs/online.md), then exponential gaps of mean 100 / rate steps until `duration`;
  releases are rounded down to steps, so they are non-decreasing in stream order.
- A task needs one skill (reqcap) and 1 to 3 robots (reqno), never more than the robots
  holding the skill that stay the whole stream (the retiree left out), so every task is
  staffable at every step; its work is 3 to 10 steps, its site uniform on the field.
- DEADLINE_SHARE of the tasks have a deadline: release + a slack of 60 to 150 steps.
- DEP_SHARE of the tasks hard-depend on one of the last 5 tasks released before them
  (strictly earlier: the mission validator refuses a dependency released later).
- One robot joins (at a random site, random skills) at the first release step at or
  after duration // 3, and one of the starting team retires at the first one at or after
  2 * duration // 3 (at a release step: the plan strategy's planner cannot revise when
  no task is left, see docs/online.md); the last release step if none is that late.
- Every stream is checked by the mission validator (`parse_mission`).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any

from robot_agent.core.model import MissionSpec, RobotSpec
from services.protocol.mission import parse_mission

SKILLS = ("sense", "push", "lift", "carry")
SPEEDS = (0.8, 1.0, 1.2, 1.5)
FIELD = 50.0
TEAM = 7
DEADLINE_SHARE = 0.3
DEP_SHARE = 0.25
SLACK = (60, 150)
WORK = (3, 10)


@dataclass(frozen=True)
class Stream:
    """A stream: the mission (every task with its `release`), the robot that joins and
    the one that retires (with their steps), and how it was drawn."""

    seed: int
    rate: float
    duration: int
    mission: MissionSpec
    joins: tuple[tuple[RobotSpec, int], ...]
    retires: tuple[tuple[str, int], ...]

    @property
    def robots(self) -> tuple[RobotSpec, ...]:
        """Every robot that takes part at some step (the team, then the joiners)."""
        return self.mission.team + tuple(r for r, _ in self.joins)

    def team_changes(self) -> tuple[dict[int, list[RobotSpec]], dict[int, list[str]]]:
        """The joiners and the retiring robots, by the step they join or retire at."""
        joins: dict[int, list[RobotSpec]] = {}
        for spec, s in self.joins:
            joins.setdefault(s, []).append(spec)
        retires: dict[int, list[str]] = {}
        for rid, s in self.retires:
            retires.setdefault(s, []).append(rid)
        return joins, retires


def _robot(rng: random.Random, rid: str, skills: set[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "capabilities": sorted(skills),
        "speed": rng.choice(SPEEDS),
        "start": [round(rng.uniform(0, FIELD), 1), round(rng.uniform(0, FIELD), 1)],
    }


def generate_stream(seed: int, rate: float, duration: int = 300) -> Stream:
    """The stream of the module rules."""
    if rate <= 0 or duration < 3:
        raise ValueError("need a positive rate and a duration of at least 3 steps")
    rng = random.Random(f"online:{seed}:{float(rate)!r}:{duration}")
    held = [set(rng.sample(SKILLS, rng.choice((1, 2, 2, 3)))) for _ in range(TEAM)]
    for s in SKILLS:  # every skill held by at least three robots
        while sum(s in h for h in held) < 3:
            rng.choice([h for h in held if s not in h]).add(s)
    team = [_robot(rng, f"r{i + 1}", h) for i, h in enumerate(held)]
    retiree = team[rng.randrange(TEAM)]["id"]
    joiner = _robot(rng, f"r{TEAM + 1}", set(rng.sample(SKILLS, rng.choice((1, 2, 3)))))
    staying = [set(r["capabilities"]) for r in team if r["id"] != retiree]
    tasks: list[dict[str, Any]] = []
    t = 0.0
    while t < duration:
        i = len(tasks)
        release = int(t)
        skill = rng.choice(SKILLS)
        able = sum(skill in h for h in staying)
        task: dict[str, Any] = {
            "id": f"t{i}",
            "kind": "work",
            "reqcap": [skill],
            "reqno": min(able, rng.choice((1, 1, 1, 2, 2, 3))),
            "location": [round(rng.uniform(0, FIELD), 1), round(rng.uniform(0, FIELD), 1)],
            "work": rng.randint(*WORK),
            "release": release,
        }
        if rng.random() < DEADLINE_SHARE:
            task["deadline"] = release + rng.randint(*SLACK)
        earlier = [j for j in range(max(0, i - 5), i) if tasks[j]["release"] < release]
        if earlier and rng.random() < DEP_SHARE:
            task["hard_deps"] = [f"t{rng.choice(earlier)}"]
        tasks.append(task)
        t += rng.expovariate(rate / 100.0)
    data = {"name": f"online-{seed}-r{rate:g}", "tasks": tasks, "team": team}
    mission = parse_mission(data).to_spec()
    spec = RobotSpec.of(joiner["id"], joiner["capabilities"], joiner["speed"], joiner["start"])
    join, retire = _release_at(tasks, duration // 3), _release_at(tasks, 2 * duration // 3)
    return Stream(seed, rate, duration, mission, ((spec, join),), ((retiree, retire),))


def _release_at(tasks: list[dict[str, Any]], step: int) -> int:
    """The first release step at or after `step` (the last one when none is)."""
    late = [int(t["release"]) for t in tasks if t["release"] >= step]
    return min(late) if late else int(tasks[-1]["release"])
