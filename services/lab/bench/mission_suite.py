"""`mrcf bench mission` and `mrcf bench missions`: mrcf's strategies against the exact
reference of any mission (`mission_ref`).

`bench_mission`: one mission, one strategy, one loss rate, over seeds: the median of the
simulated runs' steps, the CP-SAT reference (best makespan found, its lower bound) and
steps / reference. `valid`: every run completed with no trace-validator violation.

The suite (`run_suite`): generated missions (`generate_mission`) and the shipped
missions/construction-9.json and missions/warehouse-5.json, each run with both
strategies at 0%, 30% and 50% message loss and with one kill (0% loss), against the
CP-SAT reference and the central open-loop baseline (the reference schedule executed in
discrete steps with no coordination cost, `mission_ref.open_loop_steps`).

The kill, per mission and strategy, chosen deterministically from that strategy's
lossless run of seed 0 (L steps): at step k = L // 3, the robot that was working at the
latest step before k (ties: lowest id) among those whose loss leaves every task
staffable (else the lowest such id). Each kill run is measured against the survivors'
optimum from the kill step (`mission_ref.state_from_trace`: what is achieved, the work in
progress, where the survivors stand at step k), computed once per distinct state.

Generated missions (seeded, `random.Random(f"mission-suite:{seed}")`): 5 to 40 tasks, 3
to 12 robots on a 100 x 100 field, 3 to 5 skills, robots with 1 to 3 skills and speeds
0.8 to 1.5; a task needs one skill (reqcap) or, one in five, two skills jointly
(jointcap); coalitions of 1 to 4 robots (reqno), never more than the qualified robots
less one, so every task stays staffable after any one robot dies; each task has up to 2
hard and, one in four, a soft dependency on tasks shortly before it (a DAG). Every
generated mission is checked by `parse_mission` and `staffable_after_failures(spec, 1)`.
"""

from __future__ import annotations

import itertools
import json
import random
import statistics
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from robot_agent.core.model import MissionSpec, RobotSpec, Task, covers
from robot_agent.core.strategy import STRATEGIES, check_strategy, planner_factory
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.bench.mission_ref import (
    MissionSchedule,
    StartState,
    check_mission_schedule,
    open_loop_steps,
    schedule_from_trace,
    solve_mission,
    state_from_trace,
)
from services.lab.validator import validate
from services.protocol.mission import load_mission, parse_mission, staffable_after_failures

SKILLS = ("sense", "push", "lift", "carry", "weld")
SPEEDS = (0.8, 1.0, 1.2, 1.5)
FIELD = 100.0
# (tasks, robots) of the suite's generated missions, seeds 1, 2, ...
SIZES = ((5, 3), (8, 4), (10, 5), (12, 6), (15, 6), (18, 7), (22, 8), (26, 9), (30, 10), (40, 12))
SHIPPED = ("missions/construction-9.json", "missions/warehouse-5.json")
LOSSES = (0.0, 0.3, 0.5)
CONDITIONS = ("loss0", "loss30", "loss50", "kill")
MAX_STEPS = 20_000


# --- generated missions ----------------------------------------------------------------


def _robust(task: dict[str, Any], team: Sequence[RobotSpec]) -> bool:
    """Whether `task` stays staffable after any one robot of `team` dies."""
    t = _core_task(task)
    able = [r for r in team if r.can_do(t)]
    for dead in [None, *able]:
        left = [r.capabilities for r in able if r is not dead]
        if not any(covers(list(c), t.jointcap) for c in itertools.combinations(left, t.reqno)):
            return False
    return True


def _core_task(d: dict[str, Any]) -> Task:
    return Task(
        d["id"],
        d["kind"],
        frozenset(d["reqcap"]),
        d["reqno"],
        (float(d["location"][0]), float(d["location"][1])),
        d["work"],
        jointcap=frozenset(d.get("jointcap", ())),
    )


def generate_mission(
    seed: int, tasks: int | None = None, robots: int | None = None
) -> dict[str, Any]:
    """A mission file's JSON (module docstring); the same seed gives the same mission."""
    rng = random.Random(f"mission-suite:{seed}")
    n_tasks = tasks if tasks is not None else rng.randint(5, 40)
    n_robots = robots if robots is not None else rng.randint(3, 12)
    if n_tasks < 1 or n_robots < 2:
        raise ValueError("need at least 1 task and 2 robots")
    skills = list(SKILLS[: rng.randint(3, len(SKILLS))])
    held: list[set[str]] = [
        set(rng.sample(skills, rng.choice((1, 2, 2, 3)))) for _ in range(n_robots)
    ]
    for s in skills:  # every skill held by at least two robots
        while sum(s in h for h in held) < 2:
            rng.choice([h for h in held if s not in h]).add(s)
    team: list[dict[str, Any]] = [
        {
            "id": f"r{i + 1}",
            "capabilities": sorted(h),
            "speed": rng.choice(SPEEDS),
            "start": [round(rng.uniform(0, FIELD), 1), round(rng.uniform(0, FIELD), 1)],
        }
        for i, h in enumerate(held)
    ]
    specs = [RobotSpec.of(r["id"], r["capabilities"], r["speed"], r["start"]) for r in team]
    out: list[dict[str, Any]] = []
    for i in range(n_tasks):
        joint = rng.random() < 0.2
        t: dict[str, Any] = {
            "id": f"t{i}",
            "kind": "joint" if joint else "work",
            "reqcap": [] if joint else [rng.choice(skills)],
            "reqno": rng.choice((2, 2, 3)) if joint else rng.choice((1, 1, 1, 2, 2, 3, 4)),
            "location": [round(rng.uniform(0, FIELD), 1), round(rng.uniform(0, FIELD), 1)],
            "work": rng.randint(2, 10),
        }
        if joint:
            t["jointcap"] = sorted(rng.sample(skills, 2))
        while not _robust(t, specs):
            if t["reqno"] > 1:
                t["reqno"] -= 1
            else:  # one robot holding both skills is gone: one skill will do
                t["jointcap"] = t["jointcap"][:1]
        recent = list(range(max(0, i - 8), i))
        hard = sorted(rng.sample(recent, min(len(recent), rng.choice((0, 1, 1, 2)))))
        t["hard_deps"] = [f"t{j}" for j in hard]
        rest = [j for j in recent if j not in hard]
        t["soft_deps"] = [f"t{rng.choice(rest)}"] if rest and rng.random() < 0.25 else []
        out.append(t)
    mission = {"name": f"gen-{seed:02d}-{n_tasks}t{n_robots}r", "tasks": out, "team": team}
    spec = parse_mission(mission).to_spec()  # raises if it were invalid or unstaffable
    problems = staffable_after_failures(spec, 1)
    if problems:
        raise AssertionError(f"generated mission not robust to one failure: {problems}")
    return mission


def suite_missions() -> list[MissionSpec]:
    gen = [parse_mission(generate_mission(i + 1, t, r)).to_spec() for i, (t, r) in enumerate(SIZES)]
    return gen + [load_mission(p).to_spec() for p in SHIPPED]


# --- runs --------------------------------------------------------------------------------


def run_once(
    mission: MissionSpec,
    strategy: str,
    seed: int,
    loss: float = 0.0,
    kills: tuple[tuple[str, int], ...] = (),
    poses: bool = False,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One validated simulated run: its summary, and its trace."""
    t0 = time.perf_counter()
    factory = planner_factory(strategy, mission.team, mission.tasks)
    cfg = SimConfig(seed=seed, loss=loss, kills=kills, max_steps=MAX_STEPS, record_poses=poses)
    res = run_sim(mission, cfg, planner=factory)
    violations = [str(v) for v in validate(mission, res.trace)]
    row = {
        "seed": seed,
        "loss": loss,
        "steps": res.steps,
        "completed": res.completed,
        "valid": res.completed and not violations,
        "violations": violations[:5],
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    return row, res.trace


def _median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def _ratio(value: float | None, ref: float | None) -> float | None:
    return round(value / ref, 4) if value is not None and ref else None


def bench_mission(
    path: str, loss: float, seeds: int, strategy: str, time_limit: float = 30.0
) -> dict[str, Any]:
    """`mrcf bench mission`: the JSON keys of the command, plus `detail` (for the table)."""
    mission = load_mission(path).to_spec()
    check_strategy(strategy)
    runs = [run_once(mission, strategy, s, loss)[0] for s in range(max(1, seeds))]
    ref = reference(mission, time_limit)
    steps = _median([r["steps"] for r in runs])
    return {
        "mission": mission.name,
        "steps": steps,
        "reference": round(ref.makespan, 2),
        "lower_bound": round(ref.lower_bound, 2),
        "ratio": _ratio(steps, ref.makespan),
        "valid": all(r["valid"] for r in runs),
        "strategy": strategy,
        "detail": {
            "loss": loss,
            "optimal": ref.optimal,
            "solver": ref.solver,
            "cpsat_wall_s": ref.wall_s,
            "open_loop": open_loop_steps(mission, ref),
            "runs": runs,
        },
    }


def lossless_hints(mission: MissionSpec) -> list[MissionSchedule]:
    """The schedules both strategies' lossless runs of seed 0 executed (CP-SAT hints)."""
    hints = []
    for strategy in STRATEGIES:
        row, trace = run_once(mission, strategy, 0, 0.0)
        h = schedule_from_trace(mission, trace) if row["valid"] else None
        if h is not None:
            hints.append(h)
    return hints


def reference(
    mission: MissionSpec,
    time_limit: float,
    state: StartState | None = None,
    hints: Sequence[MissionSchedule] | None = None,
) -> MissionSchedule:
    """The checked CP-SAT reference, warm-started from `hints` (default: both
    strategies' lossless runs of seed 0): it depends on the mission and the time limit
    only, never on the strategy measured against it."""
    if hints is None:
        hints = lossless_hints(mission) if state is None else []
    return _checked(mission, solve_mission(mission, time_limit, state=state, hints=hints), state)


def mission_table(res: dict[str, Any]) -> str:
    d = res["detail"]
    seeds = ", ".join(str(r["steps"]) for r in d["runs"])
    rows = [
        ("mission", res["mission"]),
        ("strategy", res["strategy"]),
        ("loss", f"{d['loss']:g}"),
        ("steps (median)", f"{res['steps']:g}   (seeds: {seeds})"),
        ("CP-SAT best", f"{res['reference']:.2f}  ({d['solver']}, {d['cpsat_wall_s']:.1f} s)"),
        ("lower bound", f"{res['lower_bound']:.2f}" + ("  (optimal)" if d["optimal"] else "")),
        ("open loop", str(d["open_loop"])),
        ("ratio", "—" if res["ratio"] is None else f"{res['ratio']:.3f}"),
        ("valid", str(res["valid"])),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


# --- the suite ----------------------------------------------------------------------------


def _kill_choice(mission: MissionSpec, trace: list[dict[str, Any]], steps: int) -> tuple[str, int]:
    """The robot and step of the module docstring's kill."""
    k = max(1, steps // 3)
    ids = [r.id for r in mission.team]
    last: dict[str, int] = {}
    for ev in trace:
        if ev.get("ev") == "work" and int(ev["step"]) < k:
            for r in ev["robots"]:
                last[str(r)] = int(ev["step"])
    safe = [
        rid
        for rid in ids
        if not staffable_after_failures(
            MissionSpec(mission.name, mission.tasks, tuple(r for r in mission.team if r.id != rid)),
            0,
        )
    ]
    if not safe:
        raise ValueError(f"{mission.name}: no robot can die with every task staffable")
    busy = sorted((-last[r], r) for r in safe if r in last)
    return (busy[0][1] if busy else sorted(safe)[0]), k


def simulate_mission(mission: MissionSpec, seeds: int) -> dict[str, Any]:
    """Every run of one mission (both strategies, every condition), with the kill states
    (the survivors' optima are computed afterwards, in the parent process)."""
    out: dict[str, Any] = {"mission": mission.name, "strategies": {}}
    for strategy in STRATEGIES:
        conds: dict[str, Any] = {}
        for loss, name in zip(LOSSES, CONDITIONS, strict=False):
            conds[name] = [run_once(mission, strategy, s, loss) for s in range(seeds)]
        first, trace = conds["loss0"][0]
        hint = schedule_from_trace(mission, trace) if first["valid"] else None
        if hint is not None:
            out.setdefault("hints", []).append(hint)
        robot, k = _kill_choice(mission, trace, first["steps"])
        kills = ((robot, k),)
        kill_runs = []
        for s in range(seeds):
            row, tr = run_once(mission, strategy, s, 0.0, kills, poses=True)
            st = state_from_trace(mission, tr, k)
            row["hint"] = schedule_from_trace(mission, tr, st) if row["valid"] else None
            row["state"] = {
                "step": st.step,
                "achieved": sorted(st.achieved),
                "progress": dict(sorted(st.progress.items())),
                "positions": {r: list(p) for r, p in sorted(st.positions.items())},
            }
            kill_runs.append(row)
        out["strategies"][strategy] = {
            **{c: [row for row, _ in runs] for c, runs in conds.items()},
            "kill": kill_runs,
            "kill_at": {"robot": robot, "step": k},
        }
    return out


def _state(d: dict[str, Any]) -> StartState:
    return StartState(
        int(d["step"]),
        frozenset(d["achieved"]),
        {t: int(p) for t, p in d["progress"].items()},
        {r: (float(p[0]), float(p[1])) for r, p in d["positions"].items()},
    )


def _summary(rows: list[dict[str, Any]], refs: Sequence[float]) -> dict[str, Any]:
    steps = _median([r["steps"] for r in rows])
    ratios = [r["steps"] / ref for r, ref in zip(rows, refs, strict=True)]
    return {
        "steps": steps,
        "ratio": round(_median(ratios), 4),
        "valid": all(r["valid"] for r in rows),
        "seeds": [r["steps"] for r in rows],
    }


def run_suite(
    out_dir: Path, seeds: int = 5, time_limit: float = 10.0, workers: int = 2
) -> dict[str, Any]:
    """`mrcf bench missions`: writes missions.json, missions.md, missions.png."""
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    missions = suite_missions()
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        futures = [pool.submit(simulate_mission, m, seeds) for m in missions]
        sims = []
        for m, f in zip(missions, futures, strict=True):
            sims.append(f.result())
            print(f"simulated {m.name} ({time.perf_counter() - t0:.0f} s)", flush=True)
    t_sim = time.perf_counter() - t0
    rows = []
    for m, sim in zip(missions, sims, strict=True):
        ref = reference(m, time_limit, hints=sim.pop("hints", []))
        row: dict[str, Any] = {
            "mission": m.name,
            "tasks": len(m.tasks),
            "robots": len(m.team),
            "cpsat": round(ref.makespan, 2),
            "lower_bound": round(ref.lower_bound, 2),
            "optimal": ref.optimal,
            "cpsat_wall_s": ref.wall_s,
            "open_loop": open_loop_steps(m, ref),
        }
        for strategy, conds in sim["strategies"].items():
            for c in CONDITIONS[:-1]:
                row[f"{strategy}_{c}"] = _summary(conds[c], [ref.makespan] * seeds)
            cache: dict[str, MissionSchedule] = {}
            hints: dict[str, list[MissionSchedule]] = {}
            for r in conds["kill"]:
                key = json.dumps(r["state"], sort_keys=True)
                h = r.pop("hint")
                hints.setdefault(key, []).extend([h] if h is not None else [])
            refs = []
            for r in conds["kill"]:
                key = json.dumps(r["state"], sort_keys=True)
                if key not in cache:
                    st = _state(r["state"])
                    cache[key] = reference(m, time_limit, st, hints[key])
                refs.append(cache[key].makespan)
            kill = _summary(conds["kill"], refs)
            kill |= {
                "at": conds["kill_at"],
                "survivors_reference": round(_median(refs), 2),
                "survivors_lower_bound": round(min(s.lower_bound for s in cache.values()), 2),
                "states": len(cache),
            }
            row[f"{strategy}_kill"] = kill
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if not isinstance(v, dict)}), flush=True)
    wall = time.perf_counter() - t0
    result = {
        "seeds": seeds,
        "cpsat_time_limit_s": time_limit,
        "wall_s": round(wall, 1),
        "simulation_wall_s": round(t_sim, 1),
        "missions": rows,
        "runs": sims,
    }
    (out_dir / "missions.json").write_text(json.dumps(result, indent=1) + "\n")
    (out_dir / "missions.md").write_text(suite_markdown(result))
    _plot(rows, out_dir / "missions.png")
    return result


def _checked(m: MissionSpec, s: MissionSchedule, st: StartState | None) -> MissionSchedule:
    problems = check_mission_schedule(m, s, st)
    if problems:  # a bug of the model, never the mission's
        raise AssertionError(f"{m.name}: the reference schedule is invalid: {problems}")
    return s


def _cell(c: dict[str, Any]) -> str:
    return f"{c['steps']:g} ({c['ratio']:.2f})"


def suite_markdown(res: dict[str, Any]) -> str:
    heads = [f"{s} {c}" for s in STRATEGIES for c in CONDITIONS]
    lines = [
        f"Median steps of {res['seeds']} seeds (and the median of steps / reference) per "
        "strategy and condition: loss 0%, 30%, 50%, and one kill at 1/3 of the lossless run "
        "(against the survivors' optimum from the kill step). CP-SAT "
        f"{res['cpsat_time_limit_s']:g} s per solve; * = proven optimal (the lower bound is "
        "then the optimum up to 0.01 per leg). Open loop: the CP-SAT schedule executed in "
        f"steps with no coordination cost. Suite wall time {res['wall_s']:g} s.",
        "",
        "| mission | tasks | robots | CP-SAT best | lower bound | open loop | "
        + " | ".join(heads)
        + " | valid |",
        "|---|" + "---|" * (6 + len(heads)),
    ]
    for r in res["missions"]:
        cells = [_cell(r[f"{s}_{c}"]) for s in STRATEGIES for c in CONDITIONS]
        valid = all(r[f"{s}_{c}"]["valid"] for s in STRATEGIES for c in CONDITIONS)
        star = "*" if r["optimal"] else ""
        lines.append(
            f"| {r['mission']} | {r['tasks']} | {r['robots']} | {r['cpsat']:.2f}{star} | "
            f"{r['lower_bound']:.2f} | {r['open_loop']} | " + " | ".join(cells) + f" | {valid} |"
        )
    return "\n".join(lines) + "\n"


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CONDITIONS), figsize=(16, 4.5), sharey=True)
    labels = [r["mission"] for r in rows]
    xs = list(range(len(rows)))
    w = 0.38
    for ax, c in zip(axes, CONDITIONS, strict=True):
        for k, s in enumerate(STRATEGIES):
            ax.bar(
                [x + (k - 0.5) * w for x in xs], [r[f"{s}_{c}"]["ratio"] for r in rows], w, label=s
            )
        if c != "kill":
            ax.plot(xs, [r["open_loop"] / r["cpsat"] for r in rows], "k_", ms=12, label="open loop")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xticks(xs, labels, fontsize=6, rotation=90)
        ax.set_title(f"{c}: steps / CP-SAT reference", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
